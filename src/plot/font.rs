//! The embedded font: plotters' `ab_glyph` text path draws only fonts registered from
//! bytes (the `ttf` feature, which would search the system's fonts through fontconfig, is
//! off), so plots render the same on a machine without any font installed.

use std::sync::OnceLock;

use super::error::Result;
use plotters::style::{register_font, FontStyle};

/// The font family every text of a plot is drawn with. The bitmap backend resolves it to
/// the embedded Ubuntu Light; SVG files carry the name as their `font-family`, so a viewer
/// with Ubuntu installed shows the same face and others fall back to a similar sans serif.
pub const FAMILY: &str = "Ubuntu, Arial, Helvetica, sans-serif";

/// The bytes of the embedded face (Ubuntu Light, from `epaint_default_fonts`, under the
/// Ubuntu Font Licence).
pub const FONT_BYTES: &[u8] = epaint_default_fonts::UBUNTU_LIGHT;

static REGISTERED: OnceLock<bool> = OnceLock::new();

/// Registers the embedded font (once per process) under [`FAMILY`] and under the generic
/// names plotters falls back to (`sans-serif`, `serif`; `monospace` gets Hack Regular),
/// so no text path can ask for a font that is not there.
pub fn ensure_registered() -> Result<()> {
    let ok = *REGISTERED.get_or_init(|| {
        [
            (FAMILY, FONT_BYTES),
            ("sans-serif", FONT_BYTES),
            ("serif", FONT_BYTES),
            ("monospace", epaint_default_fonts::HACK_REGULAR),
        ]
        .into_iter()
        .all(|(name, bytes)| register_font(name, FontStyle::Normal, bytes).is_ok())
    });
    if !ok {
        bail!("the embedded plot font could not be parsed (epaint_default_fonts is damaged?)");
    }
    Ok(())
}
