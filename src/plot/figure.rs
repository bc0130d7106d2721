//! One drawing, two backends: every figure is drawn by the same code, with the same
//! geometry, into an SVG string and into an RGB buffer that becomes a PNG.
//!
//! Both are drawn at [`SUPERSAMPLE`] times the figure's size: the bitmap is then
//! box-filtered down (plotters' bitmap backend draws lines and markers without
//! anti-aliasing; its text and wide lines go through [`super::raster::Raster`]),
//! the SVG declares the figure's size and keeps the drawing's as its viewBox.

use std::cell::RefCell;

use super::error::{PlotError, Result};
use plotters::backend::RGBPixel;
use plotters::coord::Shift;
use plotters::prelude::*;

use super::font;
use super::raster::Raster;

/// Supersampling factor of the PNG (4 samples per pixel with 2).
pub const SUPERSAMPLE: u32 = 2;

/// A rendered figure.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Figure {
    /// PNG file bytes (8-bit RGB).
    pub png: Vec<u8>,
    /// SVG document.
    pub svg: String,
}

/// Sizes are given in figure pixels (the SVG's user units) and scaled to the backend's
/// pixels.
#[derive(Clone, Copy, Debug)]
pub struct Px<'a> {
    /// Backend pixels per figure pixel.
    pub scale: f64,
    /// Where raster images go (plotters' SVG backend would write one element per pixel).
    pub images: Images<'a>,
}

/// How a drawing places raster images.
#[derive(Clone, Copy, Debug)]
pub enum Images<'a> {
    /// Blitted into the bitmap.
    Blit,
    /// Collected as SVG fragments (in backend coordinates), which [`render`] puts right
    /// after the SVG's background, under everything else.
    Svg(&'a RefCell<Vec<String>>),
}

impl Px<'_> {
    /// A length in backend pixels.
    pub fn f(self, v: f64) -> f64 {
        v * self.scale
    }
    /// A coordinate or length in whole backend pixels.
    pub fn i(self, v: f64) -> i32 {
        (v * self.scale).round() as i32
    }
    /// A size in whole backend pixels, at least 1.
    pub fn u(self, v: f64) -> u32 {
        ((v * self.scale).round() as u32).max(1)
    }
}

/// Something that can draw itself on any plotters backend.
pub trait Draw {
    /// Figure size in pixels (width, height).
    fn size(&self) -> (u32, u32);
    /// Draws onto `root`, whose pixels are `px` figure pixels.
    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>, px: Px) -> Result<()>
    where
        DB::ErrorType: 'static;
}

/// Renders `d` as PNG and SVG.
pub fn render<D: Draw>(d: &D) -> Result<Figure> {
    font::ensure_registered()?;
    let (w, h) = d.size();
    if w == 0 || h == 0 || w > 10_000 || h > 10_000 {
        return Err(PlotError::Invalid(format!(
            "figure size {w}×{h} px is outside 1…10000 px"
        )));
    }
    let (W, H) = (w * SUPERSAMPLE, h * SUPERSAMPLE);
    let images = RefCell::new(Vec::new());
    let svg_px = Px {
        scale: SUPERSAMPLE as f64,
        images: Images::Svg(&images),
    };
    let px = Px {
        images: Images::Blit,
        ..svg_px
    };
    // Both backends draw the same geometry at SUPERSAMPLE× the figure size; the SVG's
    // root element then declares the figure size (its viewBox keeps the drawing's), so
    // its 1-unit strokes are half-pixel lines like the PNG's.
    let mut svg = String::new();
    {
        let root = SVGBackend::with_string(&mut svg, (W, H)).into_drawing_area();
        root.fill(&WHITE)?;
        d.draw(&root, svg_px)?;
        root.present()?;
    }
    insert_after_background(&mut svg, &images.into_inner().concat());
    let drawn = format!("<svg width=\"{W}\" height=\"{H}\" ");
    if svg.starts_with(&drawn) {
        svg.replace_range(..drawn.len(), &format!("<svg width=\"{w}\" height=\"{h}\" "));
    }
    let mut big = vec![255u8; W as usize * H as usize * 3];
    {
        let backend = BitMapBackend::<RGBPixel>::with_buffer_and_format(&mut big, (W, H))
            .map_err(super::error::draw)?;
        let root = Raster::new(backend).into_drawing_area();
        root.fill(&WHITE)?;
        d.draw(&root, px)?;
        root.present()?;
    }
    let small = downsample(&big, W as usize, H as usize, SUPERSAMPLE as usize);
    Ok(Figure {
        png: encode_png(&small, w, h)?,
        svg,
    })
}

/// Inserts `fragment` after the SVG's first element inside the root (the background
/// rectangle of `root.fill`), so it lies under everything drawn after.
fn insert_after_background(svg: &mut String, fragment: &str) {
    if fragment.is_empty() {
        return;
    }
    let Some(root_end) = svg
        .find("<svg")
        .and_then(|k| svg[k..].find('>').map(|e| k + e + 1))
    else {
        return;
    };
    let at = svg[root_end..]
        .find("<rect")
        .and_then(|k| svg[root_end + k..].find("/>").map(|e| root_end + k + e + 2))
        .unwrap_or(root_end);
    svg.insert_str(at, &format!("\n{fragment}"));
}

/// Box filter of an RGB image by an integer factor `k` (dimensions divisible by `k`).
pub(crate) fn downsample(rgb: &[u8], w: usize, h: usize, k: usize) -> Vec<u8> {
    let (ws, hs) = (w / k, h / k);
    let mut out = vec![0u8; ws * hs * 3];
    let n = (k * k) as u32;
    for ys in 0..hs {
        for xs in 0..ws {
            let mut acc = [0u32; 3];
            for dy in 0..k {
                let row = (ys * k + dy) * w;
                for dx in 0..k {
                    let p = (row + xs * k + dx) * 3;
                    acc[0] += u32::from(rgb[p]);
                    acc[1] += u32::from(rgb[p + 1]);
                    acc[2] += u32::from(rgb[p + 2]);
                }
            }
            let q = (ys * ws + xs) * 3;
            for c in 0..3 {
                out[q + c] = ((acc[c] + n / 2) / n) as u8;
            }
        }
    }
    out
}

/// PNG bytes of an 8-bit RGB image.
fn encode_png(rgb: &[u8], w: u32, h: u32) -> Result<Vec<u8>> {
    let mut bytes = Vec::new();
    {
        let mut enc = png::Encoder::new(&mut bytes, w, h);
        enc.set_color(png::ColorType::Rgb);
        enc.set_depth(png::BitDepth::Eight);
        // Per-row adaptive filtering: files 2–3× smaller than with the default filter. Fast
        // deflate: the plots of a compare in 0.9 s instead of 1.6 s, files 5 % larger.
        enc.set_compression(png::Compression::Fast);
        enc.set_adaptive_filter(png::AdaptiveFilterType::Adaptive);
        let mut writer = enc.write_header()?;
        writer.write_image_data(rgb)?;
        writer.finish()?;
    }
    Ok(bytes)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fragments_go_under_the_drawing() {
        let mut svg =
            "<svg width=\"2\" height=\"2\">\n<rect x=\"0\" fill=\"#FFFFFF\"/>\n<line/>\n</svg>".to_string();
        insert_after_background(&mut svg, "<image/>");
        let (img, rect, line) = (svg.find("<image/>"), svg.find("<rect"), svg.find("<line/>"));
        assert!(rect < img && img < line, "{svg}");
    }

    #[test]
    fn downsample_averages_blocks() {
        // 2×2 image, one block: black, white, white, black → mid grey (127.5 rounds to 128).
        let img = [0, 0, 0, 255, 255, 255, 255, 255, 255, 0, 0, 0];
        assert_eq!(downsample(&img, 2, 2, 2), vec![128, 128, 128]);
        // Factor 1 is the identity.
        assert_eq!(downsample(&img, 2, 2, 1), img.to_vec());
    }

    #[test]
    fn png_round_trips() {
        let rgb: Vec<u8> = (0..4 * 3 * 3).map(|v| (v * 7) as u8).collect();
        let bytes = encode_png(&rgb, 4, 3).expect("encodes");
        let dec = png::Decoder::new(bytes.as_slice());
        let mut reader = dec.read_info().expect("header");
        let mut buf = vec![0; reader.output_buffer_size()];
        let info = reader.next_frame(&mut buf).expect("frame");
        assert_eq!((info.width, info.height), (4, 3));
        assert_eq!(&buf[..info.buffer_size()], rgb.as_slice());
    }
}
