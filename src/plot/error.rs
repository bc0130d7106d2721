//! Why a plot could not be drawn: the input (named), the drawing, or the encoding.

/// The plotting error.
#[derive(Debug, thiserror::Error)]
pub enum PlotError {
    /// Input that cannot be drawn; the message says what and why.
    #[error("{0}")]
    Invalid(String),
    /// The drawing backend failed.
    #[error("drawing: {0}")]
    Draw(String),
    /// Encoding the picture failed.
    #[error("encoding the {what}: {message}")]
    Encode { what: &'static str, message: String },
}

/// `Result` of the plotting code (another error type where a backend's is meant).
pub type Result<T, E = PlotError> = std::result::Result<T, E>;

impl<E: std::error::Error + Send + Sync> From<plotters::drawing::DrawingAreaErrorKind<E>> for PlotError {
    fn from(e: plotters::drawing::DrawingAreaErrorKind<E>) -> Self {
        PlotError::Draw(e.to_string())
    }
}

impl<E: std::error::Error + Send + Sync> From<plotters_backend::DrawingErrorKind<E>> for PlotError {
    fn from(e: plotters_backend::DrawingErrorKind<E>) -> Self {
        PlotError::Draw(e.to_string())
    }
}

impl From<png::EncodingError> for PlotError {
    fn from(e: png::EncodingError) -> Self {
        PlotError::Encode {
            what: "PNG",
            message: e.to_string(),
        }
    }
}

impl From<gif::EncodingError> for PlotError {
    fn from(e: gif::EncodingError) -> Self {
        PlotError::Encode {
            what: "GIF",
            message: e.to_string(),
        }
    }
}

/// A backend's own error (the bitmap backend's, which plotters does not re-export) as a
/// drawing error.
pub(crate) fn draw(e: impl std::fmt::Display) -> PlotError {
    PlotError::Draw(e.to_string())
}
