//! The satellite image of Victoria Park (`satellite/VictoriaParkSatellite.png` of the data
//! folder, `./data-fetch.sh --satellite`) and its georeference.
//!
//! **Georeference.** [`Georef`] maps the image's pixels into the frame of a replay's
//! estimate (the run starts at the origin with heading 0) as the mirror's animation
//! script does (`[plot.satellite]` of the configuration, [`SatelliteConfig`]): flip the
//! rows so that row 0 is the bottom, rotate about the image centre in pixel units (the
//! canvas keeps its size; what turns out of it is cut off, the corners it uncovers are
//! empty), then stretch the canvas onto `extent`. Pixel `(u, v)` coordinates here are
//! continuous, in the file's orientation (u right, v down, pixel centres at `k + 0.5`);
//! the map is one affine transform.
//!
//! **Sampling.** [`Satellite::fill_rgb`] samples the georeferenced image (bilinear, over
//! white, faded by `fade`) for the bitmap of a plot, over the upright rectangle the turned
//! image covers ([`Georef::drawn`]: no empty corner wedges); [`Satellite::svg_element`] places the
//! original PNG in an SVG with the same affine transform, clipped to the canvas and the
//! plotting area, at opacity `1 − fade`. The canopy check of a map against the image is
//! [`crate::analysis::canopy`].

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

/// The satellite image under the maps and its georeference: where the image lies in the
/// frame of a replay's estimate (the run starts at the origin with heading 0).
///
/// The defaults are the georeference of the mirror's own animation script
/// (`data/victoria-park/satellite/PROVENANCE.md`): flip the rows so that row 0 is the
/// bottom, rotate by `rotation_deg` about the image centre (the canvas keeps its size),
/// then the canvas spans `extent`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SatelliteConfig {
    /// The image (PNG). Unset: the data folder's copy,
    /// `DATA/satellite/VictoriaParkSatellite.png` (`./data-fetch.sh --satellite`), drawn
    /// when present; a file named here (or with `--satellite`) must be readable.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub file: Option<PathBuf>,
    /// Size in pixels (width, height) of the image the georeference is for. Another
    /// image is accepted when it has the same aspect (a scaled copy such as the 290×223
    /// `VictoriaParkSatellite_lowRes.png`), rejected otherwise.
    pub pixels: [u32; 2],
    /// Rotation about the image centre (degrees), as the angle of the mirror's
    /// `scipy.ndimage.rotate(flipud(image), angle, reshape=False)`: in the estimate frame
    /// (x right, y up) the picture turns by −`rotation_deg`, so the default −7 turns it
    /// 7° counter-clockwise. Rotation happens in pixel units, before the canvas is
    /// stretched onto `extent`.
    pub rotation_deg: f64,
    /// The canvas in the estimate frame: `[x_min, x_max, y_min, y_max]` (m), as
    /// matplotlib's `imshow(extent=…)`.
    pub extent: [f64; 4],
    /// How much the image is faded towards white under the maps: 0 as it is, 1 invisible.
    pub fade: f64,
}

impl Default for SatelliteConfig {
    fn default() -> Self {
        SatelliteConfig {
            file: None,
            pixels: [580, 446],
            rotation_deg: -7.0,
            extent: [-195.0, 280.0, -80.0, 295.0],
            fade: 0.4,
        }
    }
}

/// The canopy check of a map on the satellite image (`vpslam::data::satellite`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CanopyConfig {
    /// A landmark is on canopy when the centre of a canopy pixel lies within this
    /// distance (m). The image has about 0.82 m × 0.84 m per pixel; a trunk detected at the
    /// edge of its crown is a couple of metres from the crown's centre.
    pub tolerance_m: f64,
    /// Random points drawn for the comparison share (uniform over the bounding box of the
    /// run's landmarks).
    pub random_points: usize,
    /// Seed of the random points (ChaCha8).
    pub seed: u64,
    /// The colour rule: a pixel is canopy when its brightest channel is at most this
    /// (0–255) and green is its brightest channel (see `analysis::canopy::is_canopy`).
    pub max_value: u8,
}

impl Default for CanopyConfig {
    fn default() -> Self {
        CanopyConfig {
            tolerance_m: 1.6,
            random_points: 10_000,
            seed: 1,
            max_value: 110,
        }
    }
}

/// Errors loading the satellite image.
#[derive(Debug, thiserror::Error)]
pub enum SatelliteError {
    #[error("{}: no such file", path.display())]
    Missing { path: PathBuf },
    #[error("{}: cannot read: {source}", path.display())]
    Read { path: PathBuf, source: std::io::Error },
    #[error("{}: not a readable PNG image: {message}", path.display())]
    Decode { path: PathBuf, message: String },
    #[error(
        "{}: the image is {width}×{height} px, but the georeference [plot.satellite] is for {}×{} px (or a copy of the same aspect): set plot.satellite.pixels and extent for this image",
        path.display(), pixels[0], pixels[1]
    )]
    Size {
        path: PathBuf,
        width: u32,
        height: u32,
        pixels: [u32; 2],
    },
}

impl SatelliteError {
    /// The image is not there or cannot be read at all (as opposed to an image that does
    /// not fit the georeference).
    pub fn is_unavailable(&self) -> bool {
        !matches!(self, SatelliteError::Size { .. })
    }
}

/// An affine map `[x, y] = M [u, v] + t` from image pixels to the estimate frame, and
/// the canvas it is cut to.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Georef {
    /// `[m00, m01, m10, m11]`, row major.
    pub m: [f64; 4],
    pub t: [f64; 2],
    /// The canvas `[x_min, x_max, y_min, y_max]` (m).
    pub extent: [f64; 4],
    /// Image size in pixels.
    pub size: (u32, u32),
}

impl Georef {
    /// The georeference of `cfg` for an image of `width`×`height` pixels.
    pub fn new(cfg: &SatelliteConfig, width: u32, height: u32) -> Georef {
        let (w, h) = (f64::from(width), f64::from(height));
        let [x0, x1, y0, y1] = cfg.extent;
        let (sx, sy) = ((x1 - x0) / w, (y1 - y0) / h);
        // The picture turns by θ = −rotation_deg counter-clockwise (y up): canvas
        // (a, b) = centre + R(θ) ((u, h − v) − centre), b up; then x = x0 + sx a,
        // y = y0 + sy b.
        let (s, c) = (-cfg.rotation_deg).to_radians().sin_cos();
        let (cw, ch) = (w / 2.0, h / 2.0);
        // a = c u + s v + (cw − c cw − s ch); b = s u − c v + (ch − s cw + c ch).
        let a0 = cw - c * cw - s * ch;
        let b0 = ch - s * cw + c * ch;
        Georef {
            m: [sx * c, sx * s, sy * s, -sy * c],
            t: [x0 + sx * a0, y0 + sy * b0],
            extent: cfg.extent,
            size: (width, height),
        }
    }

    /// Estimate-frame position of pixel coordinates `(u, v)`.
    pub fn to_world(&self, u: f64, v: f64) -> (f64, f64) {
        let m = &self.m;
        (m[0] * u + m[1] * v + self.t[0], m[2] * u + m[3] * v + self.t[1])
    }

    /// Pixel coordinates of an estimate-frame position.
    pub fn to_pixel(&self, x: f64, y: f64) -> (f64, f64) {
        let m = &self.m;
        let det = m[0] * m[3] - m[1] * m[2];
        let (dx, dy) = (x - self.t[0], y - self.t[1]);
        ((m[3] * dx - m[1] * dy) / det, (-m[2] * dx + m[0] * dy) / det)
    }

    /// Pixel coordinates of `(x, y)` when the point shows image: inside the canvas and
    /// inside the (rotated) image.
    pub fn visible(&self, x: f64, y: f64) -> Option<(f64, f64)> {
        let [x0, x1, y0, y1] = self.extent;
        if !(x >= x0 && x <= x1 && y >= y0 && y <= y1) {
            return None;
        }
        let (u, v) = self.to_pixel(x, y);
        let (w, h) = (f64::from(self.size.0), f64::from(self.size.1));
        (u >= 0.0 && v >= 0.0 && u <= w && v <= h).then_some((u, v))
    }

    /// The upright rectangle `[x_min, x_max, y_min, y_max]` (m) the plots draw the image
    /// over: of the rectangles centred on the canvas that the rotated image covers
    /// everywhere, the largest. Drawn there, the image ends in straight edges along the
    /// axes, not in the empty (white) wedges the rotation uncovers at the canvas corners;
    /// the canopy check still reads all of the image ([`Georef::visible`]).
    pub fn drawn(&self) -> [f64; 4] {
        let [x0, x1, y0, y1] = self.extent;
        let (w, h) = (f64::from(self.size.0), f64::from(self.size.1));
        let (sx, sy) = ((x1 - x0) / w, (y1 - y0) / h);
        // m = [sx c, sx s, ...]: the rotation's cosine and sine.
        let (c, s) = ((self.m[0] / sx).abs(), (self.m[1] / sx).abs());
        let (half_w, half_h) = (w / 2.0, h / 2.0);
        // Half sizes (a, b) in canvas pixels: the corners (±a, ±b) inside the turned
        // image (a c + b s ≤ w/2, a s + b c ≤ h/2) and inside the canvas.
        let b_of = |a: f64| {
            let mut b = half_h.min((half_h - a * s) / c);
            if s > 0.0 {
                b = b.min((half_w - a * c) / s);
            }
            b.max(0.0)
        };
        const STEPS: usize = 4096;
        let (a, b) = (0..=STEPS)
            .map(|k| half_w * k as f64 / STEPS as f64)
            .map(|a| (a, b_of(a)))
            .fold(
                (0.0, 0.0),
                |best, q| if q.0 * q.1 > best.0 * best.1 { q } else { best },
            );
        // A millionth in, so that rounding never puts a corner just outside the image.
        let (a, b) = (a * (1.0 - 1e-6), b * (1.0 - 1e-6));
        let (cx, cy) = ((x0 + x1) / 2.0, (y0 + y1) / 2.0);
        [cx - a * sx, cx + a * sx, cy - b * sy, cy + b * sy]
    }

    /// Metres per pixel along u and v.
    pub fn pixel_size(&self) -> (f64, f64) {
        (self.m[0].hypot(self.m[2]), self.m[1].hypot(self.m[3]))
    }
}

/// A decoded satellite image with its georeference.
#[derive(Clone, PartialEq)]
pub struct Satellite {
    /// Where it was read from (for messages).
    pub path: PathBuf,
    width: u32,
    height: u32,
    /// 8-bit RGBA, rows top to bottom as in the file.
    rgba: Vec<u8>,
    /// The PNG file as read (embedded as it is in SVGs).
    file: Vec<u8>,
    pub georef: Georef,
    /// Fade towards white under the maps (0…1).
    pub fade: f64,
}

impl std::fmt::Debug for Satellite {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Satellite")
            .field("path", &self.path)
            .field("size", &(self.width, self.height))
            .field("georef", &self.georef)
            .field("fade", &self.fade)
            .finish()
    }
}

impl Satellite {
    /// Reads a PNG and checks its size against the georeference of `cfg`.
    pub fn load(path: &Path, cfg: &SatelliteConfig) -> Result<Satellite, SatelliteError> {
        let file = match std::fs::read(path) {
            Ok(b) => b,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
                return Err(SatelliteError::Missing { path: path.into() })
            }
            Err(source) => {
                return Err(SatelliteError::Read {
                    path: path.into(),
                    source,
                })
            }
        };
        Satellite::from_png(path, file, cfg)
    }

    /// [`Satellite::load`] of PNG bytes already read (`path` names them in errors).
    pub fn from_png(path: &Path, file: Vec<u8>, cfg: &SatelliteConfig) -> Result<Satellite, SatelliteError> {
        let decode_err = |message: String| SatelliteError::Decode {
            path: path.into(),
            message,
        };
        let (width, height, rgba) = decode_rgba(&file).map_err(decode_err)?;
        let [pw, ph] = cfg.pixels;
        // Same size, or the same aspect within a pixel (a scaled copy).
        let expected_h = f64::from(width) * f64::from(ph) / f64::from(pw);
        if (expected_h - f64::from(height)).abs() > 1.0 {
            return Err(SatelliteError::Size {
                path: path.into(),
                width,
                height,
                pixels: cfg.pixels,
            });
        }
        Ok(Satellite {
            path: path.into(),
            width,
            height,
            rgba,
            file,
            georef: Georef::new(cfg, width, height),
            fade: cfg.fade,
        })
    }

    /// Image size in pixels.
    pub fn size(&self) -> (u32, u32) {
        (self.width, self.height)
    }

    /// RGBA of pixel (column `i`, row `j` from the top of the file).
    pub fn pixel(&self, i: u32, j: u32) -> [u8; 4] {
        let k = (j as usize * self.width as usize + i as usize) * 4;
        [self.rgba[k], self.rgba[k + 1], self.rgba[k + 2], self.rgba[k + 3]]
    }

    /// The image at `(x, y)` (estimate frame), bilinear between pixel centres and
    /// composited over white, as RGB in 0…255; `None` where there is no image.
    pub fn sample(&self, x: f64, y: f64) -> Option<[f64; 3]> {
        let (u, v) = self.georef.visible(x, y)?;
        let (w, h) = (self.width as i64, self.height as i64);
        let (fu, fv) = (u - 0.5, v - 0.5);
        let (i0, j0) = (fu.floor() as i64, fv.floor() as i64);
        let (tu, tv) = (fu - i0 as f64, fv - j0 as f64);
        let mut acc = [0.0f64; 4];
        for (di, dj, wgt) in [
            (0, 0, (1.0 - tu) * (1.0 - tv)),
            (1, 0, tu * (1.0 - tv)),
            (0, 1, (1.0 - tu) * tv),
            (1, 1, tu * tv),
        ] {
            let (i, j) = ((i0 + di).clamp(0, w - 1), (j0 + dj).clamp(0, h - 1));
            let p = self.pixel(i as u32, j as u32);
            let a = f64::from(p[3]) / 255.0 * wgt;
            for c in 0..3 {
                acc[c] += f64::from(p[c]) * a;
            }
            acc[3] += a;
        }
        // Premultiplied sum over white.
        Some([
            acc[0] + 255.0 * (1.0 - acc[3]),
            acc[1] + 255.0 * (1.0 - acc[3]),
            acc[2] + 255.0 * (1.0 - acc[3]),
        ])
    }

    /// Fills an RGB buffer of `size` pixels whose pixel `(i, j)` centre lies at
    /// `to_world(i + 0.5, j + 0.5)`: the faded image where there is one, white elsewhere.
    pub fn fill_rgb(&self, size: (u32, u32), to_world: impl Fn(f64, f64) -> (f64, f64)) -> Vec<u8> {
        let (w, h) = (size.0 as usize, size.1 as usize);
        let mut out = vec![255u8; w * h * 3];
        let keep = 1.0 - self.fade;
        let [dx0, dx1, dy0, dy1] = self.georef.drawn();
        for j in 0..h {
            for i in 0..w {
                let (x, y) = to_world(i as f64 + 0.5, j as f64 + 0.5);
                if !(x >= dx0 && x <= dx1 && y >= dy0 && y <= dy1) {
                    continue;
                }
                if let Some(c) = self.sample(x, y) {
                    let k = (j * w + i) * 3;
                    for ch in 0..3 {
                        out[k + ch] = (255.0 - (255.0 - c[ch]) * keep).round().clamp(0.0, 255.0) as u8;
                    }
                }
            }
        }
        out
    }

    /// An SVG fragment drawing the image: `to_svg` maps the estimate frame into the SVG's
    /// user units (x right, y down: `[kx, 0, 0, −ky]` scaling plus an offset, given as
    /// `(kx, ox, ky, oy)` with X = ox + kx x, Y = oy − ky y); `clip` is the plotting area
    /// `(left, top, right, bottom)` in user units.
    pub fn svg_element(&self, (kx, ox, ky, oy): (f64, f64, f64, f64), clip: (f64, f64, f64, f64)) -> String {
        use base64::Engine;
        let g = &self.georef;
        // Pixel → world → SVG: X = ox + kx (m0 u + m1 v + t0), Y = oy − ky (m2 u + m3 v + t1).
        let (a, c, e) = (kx * g.m[0], kx * g.m[1], ox + kx * g.t[0]);
        let (b, d, f) = (-ky * g.m[2], -ky * g.m[3], oy - ky * g.t[1]);
        let [x0, x1, y0, y1] = g.drawn();
        let left = clip.0.max(ox + kx * x0);
        let right = clip.2.min(ox + kx * x1);
        let top = clip.1.max(oy - ky * y1);
        let bottom = clip.3.min(oy - ky * y0);
        if !(right > left && bottom > top) {
            return String::new();
        }
        let data = base64::engine::general_purpose::STANDARD.encode(&self.file);
        format!(
            "<clipPath id=\"vpslam-satellite\"><rect x=\"{left:.3}\" y=\"{top:.3}\" width=\"{:.3}\" height=\"{:.3}\"/></clipPath>\n<g clip-path=\"url(#vpslam-satellite)\"><image x=\"0\" y=\"0\" width=\"{}\" height=\"{}\" preserveAspectRatio=\"none\" opacity=\"{:.3}\" transform=\"matrix({a:.6} {b:.6} {c:.6} {d:.6} {e:.3} {f:.3})\" href=\"data:image/png;base64,{data}\"/></g>\n",
            right - left,
            bottom - top,
            self.width,
            self.height,
            1.0 - self.fade,
        )
    }
}

/// 8-bit RGBA of any PNG (palette, grey, 16-bit and alpha-less images expanded).
fn decode_rgba(bytes: &[u8]) -> Result<(u32, u32, Vec<u8>), String> {
    let mut dec = png::Decoder::new(bytes);
    dec.set_transformations(png::Transformations::EXPAND | png::Transformations::STRIP_16);
    let mut reader = dec.read_info().map_err(|e| e.to_string())?;
    let (w, h) = (reader.info().width, reader.info().height);
    if w == 0 || h == 0 || u64::from(w) * u64::from(h) > 50_000_000 {
        return Err(format!("{w}×{h} px is outside the sizes read (1 px to 50 Mpx)"));
    }
    let mut buf = vec![0; reader.output_buffer_size()];
    let info = reader.next_frame(&mut buf).map_err(|e| e.to_string())?;
    buf.truncate(info.buffer_size());
    let n = w as usize * h as usize;
    let rgba = match info.color_type {
        png::ColorType::Rgba => buf,
        png::ColorType::Rgb => buf
            .chunks_exact(3)
            .flat_map(|p| [p[0], p[1], p[2], 255])
            .collect(),
        png::ColorType::GrayscaleAlpha => buf
            .chunks_exact(2)
            .flat_map(|p| [p[0], p[0], p[0], p[1]])
            .collect(),
        png::ColorType::Grayscale => buf.iter().flat_map(|&g| [g, g, g, 255]).collect(),
        png::ColorType::Indexed => return Err("palette image not expanded".into()),
    };
    if rgba.len() != n * 4 {
        return Err(format!("{} bytes of pixels for {w}×{h} px", rgba.len()));
    }
    Ok((w, h, rgba))
}

#[cfg(test)]
pub(crate) mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    fn cfg() -> SatelliteConfig {
        SatelliteConfig::default()
    }

    #[test]
    fn without_rotation_the_canvas_corners_are_the_extent() {
        let c = SatelliteConfig {
            rotation_deg: 0.0,
            ..cfg()
        };
        let g = Georef::new(&c, 580, 446);
        // Row 0 is the top of the file and the top (y_max) of the extent.
        let (x, y) = g.to_world(0.0, 0.0);
        assert!((x + 195.0).abs() < 1e-9 && (y - 295.0).abs() < 1e-9, "{x} {y}");
        let (x, y) = g.to_world(580.0, 446.0);
        assert!((x - 280.0).abs() < 1e-9 && (y + 80.0).abs() < 1e-9, "{x} {y}");
    }

    #[test]
    fn rotation_turns_the_picture_counter_clockwise_about_the_centre() {
        let g = Georef::new(&cfg(), 580, 446);
        // The centre stays at the extent's centre.
        let (x, y) = g.to_world(290.0, 223.0);
        assert!((x - 42.5).abs() < 1e-9 && (y - 107.5).abs() < 1e-9);
        // The middle of the right edge (pixel units: 290 px right of centre) moves up
        // by 290 sin 7° pixels of height.
        let (_, y) = g.to_world(580.0, 223.0);
        let up = 290.0 * 7f64.to_radians().sin() * 375.0 / 446.0;
        assert!((y - (107.5 + up)).abs() < 1e-9, "{y}");
        // to_pixel inverts to_world.
        let (u, v) = g.to_pixel(12.0, -34.0);
        let (x, y) = g.to_world(u, v);
        assert!((x - 12.0).abs() < 1e-9 && (y + 34.0).abs() < 1e-9);
    }

    #[test]
    fn plots_draw_the_image_over_an_upright_rectangle_it_covers() {
        for rotation_deg in [-7.0, 0.0, 12.0, -30.0] {
            let c = SatelliteConfig {
                rotation_deg,
                ..cfg()
            };
            let g = Georef::new(&c, 580, 446);
            let [x0, x1, y0, y1] = g.drawn();
            let [e0, e1, f0, f1] = c.extent;
            assert!(
                x0 >= e0 && x1 <= e1 && y0 >= f0 && y1 <= f1,
                "{rotation_deg}°: inside the canvas"
            );
            // Every point of it shows image: no wedge inside.
            for i in 0..=50 {
                for j in 0..=50 {
                    let x = x0 + (x1 - x0) * f64::from(i) / 50.0;
                    let y = y0 + (y1 - y0) * f64::from(j) / 50.0;
                    assert!(
                        g.visible(x, y).is_some(),
                        "{rotation_deg}°: ({x}, {y}) shows no image"
                    );
                }
            }
            // And it is the largest such: 1 % wider or taller leaves the image.
            let grow = |k: f64| {
                let (cx, cy, hx, hy) = ((x0 + x1) / 2.0, (y0 + y1) / 2.0, (x1 - x0) / 2.0, (y1 - y0) / 2.0);
                [
                    (cx - k * hx, cy - hy),
                    (cx + k * hx, cy + hy),
                    (cx - hx, cy - k * hy),
                    (cx + hx, cy + k * hy),
                ]
            };
            let corners = |pts: [(f64, f64); 4]| {
                pts.iter()
                    .flat_map(|&(x, y)| [(x, y), (x, 2.0 * ((y0 + y1) / 2.0) - y)])
                    .all(|(x, y)| g.visible(x, y).is_some())
            };
            if rotation_deg == 0.0 {
                let d = [x0 - e0, x1 - e1, y0 - f0, y1 - f1];
                assert!(
                    d.iter().all(|d| d.abs() < 1e-3),
                    "unturned: the whole canvas, {d:?}"
                );
            } else {
                assert!(!corners(grow(1.01)), "{rotation_deg}°: not the largest");
            }
        }
        // The default −7° keeps 93 % of the canvas's width and 86 % of its height.
        let g = Georef::new(&cfg(), 580, 446);
        let [x0, x1, y0, y1] = g.drawn();
        assert!(((x1 - x0) / 475.0 - 0.926).abs() < 0.005, "{}", (x1 - x0) / 475.0);
        assert!(((y1 - y0) / 375.0 - 0.860).abs() < 0.005, "{}", (y1 - y0) / 375.0);
    }

    #[test]
    fn corners_uncovered_by_the_rotation_show_no_image() {
        let g = Georef::new(&cfg(), 580, 446);
        // Turned counter-clockwise, the picture leaves the lower right corner empty...
        assert!(g.visible(279.0, -79.0).is_none());
        // ...and the centre and outside the extent are as expected.
        assert!(g.visible(42.5, 107.5).is_some());
        assert!(g.visible(300.0, 100.0).is_none());
    }

    /// A PNG of `w`×`h` RGBA pixels.
    pub(crate) fn tiny(rgba: Vec<u8>, w: u32, h: u32) -> Vec<u8> {
        let mut out = Vec::new();
        {
            let mut e = png::Encoder::new(&mut out, w, h);
            e.set_color(png::ColorType::Rgba);
            e.set_depth(png::BitDepth::Eight);
            let mut wr = e.write_header().unwrap();
            wr.write_image_data(&rgba).unwrap();
        }
        out
    }

    #[test]
    fn size_and_aspect_are_checked() {
        let c = SatelliteConfig {
            pixels: [4, 2],
            ..cfg()
        };
        let p = Path::new("x.png");
        assert!(Satellite::from_png(p, tiny(vec![0; 4 * 2 * 4], 4, 2), &c).is_ok());
        // Twice as large: the same aspect.
        assert!(Satellite::from_png(p, tiny(vec![0; 8 * 4 * 4], 8, 4), &c).is_ok());
        let e = Satellite::from_png(p, tiny(vec![0; 4 * 4 * 4], 4, 4), &c).unwrap_err();
        assert!(!e.is_unavailable());
        assert!(
            e.to_string().contains("4×4 px") && e.to_string().contains("4×2 px"),
            "{e}"
        );
        let e = Satellite::from_png(p, b"not a png".to_vec(), &c).unwrap_err();
        assert!(
            e.is_unavailable() && e.to_string().starts_with("x.png: not a readable PNG"),
            "{e}"
        );
    }

    #[test]
    fn sampling_composites_over_white_and_fades() {
        let rgba = [0u8, 0, 0, 255].repeat(4);
        let c = SatelliteConfig {
            pixels: [2, 2],
            rotation_deg: 0.0,
            extent: [0.0, 2.0, 0.0, 2.0],
            fade: 0.5,
            ..cfg()
        };
        let sat = Satellite::from_png(Path::new("t.png"), tiny(rgba, 2, 2), &c).unwrap();
        assert_eq!(sat.sample(1.0, 1.0), Some([0.0, 0.0, 0.0]));
        assert_eq!(sat.sample(3.0, 1.0), None);
        // 2×1 buffer: the left pixel on the image (black faded half way), the right off it.
        let buf = sat.fill_rgb((2, 1), |i, _| (if i < 1.0 { 1.0 } else { 5.0 }, 1.0));
        assert_eq!(buf, vec![128, 128, 128, 255, 255, 255]);
    }
}
