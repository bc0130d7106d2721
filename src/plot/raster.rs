//! The bitmap backend as the plots use it: plotters' `BitMapBackend` with two of its
//! drawing paths replaced.
//!
//! - Text: plotters' `ab_glyph` renderer ignores the glyphs' side bearings (letters end
//!   up unevenly spaced: "SL AM") and puts the baseline half a font size below the
//!   anchor. Here glyphs are laid out with their advances, kerning and bearings from the
//!   embedded font, and anchored as the SVG backend anchors them (`dy` of 0.76 em at the
//!   top, ±0.5 ex at the centre and bottom), so PNG and SVG agree.
//! - Lines wider than a pixel: plotters polygonises the whole path, which grows long
//!   miter spikes at sharp turns (every spike of a timing series). Here they are drawn
//!   as 1-pixel lines under a round brush, which has no joins.

use std::sync::OnceLock;

use ab_glyph::{point, Font, FontRef, PxScale, ScaleFont};
use plotters::backend::{BitMapBackend, RGBPixel};
use plotters_backend::text_anchor::{HPos, VPos};
use plotters_backend::{
    BackendColor, BackendCoord, BackendStyle, BackendTextStyle, DrawingBackend, DrawingErrorKind,
    FontTransform,
};

use super::font::FONT_BYTES;

fn face(family: &str) -> Option<&'static FontRef<'static>> {
    static SANS: OnceLock<Option<FontRef<'static>>> = OnceLock::new();
    static MONO: OnceLock<Option<FontRef<'static>>> = OnceLock::new();
    if family == "monospace" {
        MONO.get_or_init(|| FontRef::try_from_slice(epaint_default_fonts::HACK_REGULAR).ok())
            .as_ref()
    } else {
        SANS.get_or_init(|| FontRef::try_from_slice(FONT_BYTES).ok())
            .as_ref()
    }
}

/// Offsets of a round brush `width` pixels across.
fn brush(width: u32) -> Vec<(i32, i32)> {
    let c = (f64::from(width) - 1.0) / 2.0;
    let r2 = c * c + 0.75;
    let lo = -(c.floor() as i32);
    let n = width as i32;
    (0..n)
        .flat_map(|i| (0..n).map(move |j| (i, j)))
        .filter(|&(i, j)| (f64::from(i) - c).powi(2) + (f64::from(j) - c).powi(2) <= r2)
        .map(|(i, j)| (i + lo, j + lo))
        .collect()
}

/// A thin style: the colour of another at 1 px.
struct OnePixel(BackendColor);

impl BackendStyle for OnePixel {
    fn color(&self) -> BackendColor {
        self.0
    }
    fn stroke_width(&self) -> u32 {
        1
    }
}

/// An RGB bitmap with correct text and joint-free wide lines.
pub struct Raster<'a> {
    inner: BitMapBackend<'a, RGBPixel>,
}

impl<'a> Raster<'a> {
    /// Wraps a bitmap backend.
    pub fn new(inner: BitMapBackend<'a, RGBPixel>) -> Self {
        Raster { inner }
    }
}

type Err<'a> = DrawingErrorKind<<BitMapBackend<'a, RGBPixel> as DrawingBackend>::ErrorType>;

impl<'a> DrawingBackend for Raster<'a> {
    type ErrorType = <BitMapBackend<'a, RGBPixel> as DrawingBackend>::ErrorType;

    fn get_size(&self) -> (u32, u32) {
        self.inner.get_size()
    }
    fn ensure_prepared(&mut self) -> Result<(), Err<'a>> {
        self.inner.ensure_prepared()
    }
    fn present(&mut self) -> Result<(), Err<'a>> {
        self.inner.present()
    }
    fn draw_pixel(&mut self, point: BackendCoord, color: BackendColor) -> Result<(), Err<'a>> {
        self.inner.draw_pixel(point, color)
    }
    fn draw_line<S: BackendStyle>(
        &mut self,
        from: BackendCoord,
        to: BackendCoord,
        style: &S,
    ) -> Result<(), Err<'a>> {
        self.inner.draw_line(from, to, style)
    }
    fn draw_rect<S: BackendStyle>(
        &mut self,
        upper_left: BackendCoord,
        bottom_right: BackendCoord,
        style: &S,
        fill: bool,
    ) -> Result<(), Err<'a>> {
        self.inner.draw_rect(upper_left, bottom_right, style, fill)
    }
    fn draw_circle<S: BackendStyle>(
        &mut self,
        center: BackendCoord,
        radius: u32,
        style: &S,
        fill: bool,
    ) -> Result<(), Err<'a>> {
        self.inner.draw_circle(center, radius, style, fill)
    }
    fn fill_polygon<S: BackendStyle, I: IntoIterator<Item = BackendCoord>>(
        &mut self,
        vert: I,
        style: &S,
    ) -> Result<(), Err<'a>> {
        self.inner.fill_polygon(vert, style)
    }
    fn blit_bitmap(&mut self, pos: BackendCoord, size: (u32, u32), src: &[u8]) -> Result<(), Err<'a>> {
        self.inner.blit_bitmap(pos, size, src)
    }

    fn draw_path<S: BackendStyle, I: IntoIterator<Item = BackendCoord>>(
        &mut self,
        path: I,
        style: &S,
    ) -> Result<(), Err<'a>> {
        let color = style.color();
        if color.alpha == 0.0 {
            return Ok(());
        }
        let pts: Vec<BackendCoord> = path.into_iter().collect();
        let thin = OnePixel(color);
        if pts.len() == 1 {
            return self.inner.draw_pixel(pts[0], color);
        }
        for (dx, dy) in brush(style.stroke_width().max(1)) {
            for w in pts.windows(2) {
                self.inner
                    .draw_line((w[0].0 + dx, w[0].1 + dy), (w[1].0 + dx, w[1].1 + dy), &thin)?;
            }
        }
        Ok(())
    }

    fn draw_text<T: BackendTextStyle>(
        &mut self,
        text: &str,
        style: &T,
        pos: BackendCoord,
    ) -> Result<(), Err<'a>> {
        let color = style.color();
        if color.alpha == 0.0 || text.is_empty() {
            return Ok(());
        }
        let family = style.family();
        let Some(font) = face(family.as_str()) else {
            return Err(DrawingErrorKind::FontError(Box::new(std::io::Error::other(
                "the embedded plot font does not parse",
            ))));
        };
        // plotters sizes text as the font's height (ascent − descent) in pixels.
        let size = style.size() as f32;
        let sf = font.as_scaled(PxScale::from(size));
        let em = font
            .units_per_em()
            .map_or(size / 1.24, |u| size * u / font.height_unscaled());
        let ex = sf
            .outline_glyph(sf.scaled_glyph('x'))
            .map_or(0.5 * em, |g| -g.px_bounds().min.y);

        let mut glyphs = Vec::with_capacity(text.len());
        let (mut x, mut prev) = (0.0f32, None);
        for c in text.chars() {
            let id = sf.glyph_id(c);
            if let Some(p) = prev {
                x += sf.kern(p, id);
            }
            glyphs.push(id.with_scale_and_position(sf.scale(), point(x, 0.0)));
            x += sf.h_advance(id);
            prev = Some(id);
        }
        let anchor = style.anchor();
        let dx = match anchor.h_pos {
            HPos::Left => 0.0,
            HPos::Center => -x / 2.0,
            HPos::Right => -x,
        };
        let baseline = match anchor.v_pos {
            VPos::Top => 0.76 * em,
            VPos::Center => 0.5 * ex,
            VPos::Bottom => -0.5 * ex,
        };
        let trans = style.transform();
        let (w, h) = self.inner.get_size();
        let mut cover: Vec<(i32, i32, f32)> = Vec::new();
        for g in glyphs {
            if let Some(o) = sf.outline_glyph(g) {
                let b = o.px_bounds();
                let (ox, oy) = ((b.min.x + dx).round() as i32, (b.min.y + baseline).round() as i32);
                o.draw(|gx, gy, c| cover.push((ox + gx as i32, oy + gy as i32, c)));
            }
        }
        for (ux, uy, c) in cover {
            if c < 1.0 / 255.0 {
                continue;
            }
            let (rx, ry) = match trans {
                FontTransform::Rotate90 => (-uy, ux),
                FontTransform::Rotate180 => (-ux, -uy),
                FontTransform::Rotate270 => (uy, -ux),
                _ => (ux, uy),
            };
            let (px, py) = (pos.0 + rx, pos.1 + ry);
            if px >= 0 && py >= 0 && (px as u32) < w && (py as u32) < h {
                self.inner.draw_pixel(
                    (px, py),
                    BackendColor {
                        alpha: color.alpha * f64::from(c.min(1.0)),
                        rgb: color.rgb,
                    },
                )?;
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn brushes_are_round_and_centred() {
        assert_eq!(brush(1), vec![(0, 0)]);
        assert_eq!(brush(2).len(), 4);
        let b3 = brush(3);
        assert_eq!(b3.len(), 5, "{b3:?}");
        assert!(b3.contains(&(0, 0)) && b3.contains(&(-1, 0)) && b3.contains(&(1, 0)));
        assert_eq!(brush(4).len(), 12);
    }

    #[test]
    fn both_fonts_parse() {
        assert!(face("sans-serif").is_some());
        assert!(face("monospace").is_some());
    }
}
