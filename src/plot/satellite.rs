//! The satellite image of Victoria Park under the maps, and a check of a map against it.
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
//! **Drawing.** [`Satellite::fill_rgb`] samples the georeferenced image (bilinear, over
//! white, faded by `fade`) for the bitmap of a plot; [`Satellite::svg_element`] places the
//! original PNG in an SVG with the same affine transform, clipped to the canvas and the
//! plotting area, at opacity `1 − fade`.
//!
//! **Canopy check.** [`is_canopy`] classifies a pixel as tree canopy: its brightest
//! channel is at most `canopy.max_value` (110 of 255) and green is its brightest channel
//! (`G ≥ R` and `G ≥ B`). On this image that keeps the crowns and their shadows (dark,
//! grey-green) and drops the lawns (bright green), roads, roofs and the pool; it also
//! keeps the pond and some dark shadows of buildings. [`canopy_share`] is the share of
//! points on the image with a canopy pixel centre within `canopy.tolerance_m`;
//! [`canopy_shares`] gives it for a run's landmarks and for `canopy.random_points`
//! uniform random points (seeded) over the bounding box of those landmarks.

use std::path::{Path, PathBuf};

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::config::{CanopyConfig, SatelliteConfig};
use crate::replay::{MapRow, Summary};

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
        for j in 0..h {
            for i in 0..w {
                let (x, y) = to_world(i as f64 + 0.5, j as f64 + 0.5);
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
        let [x0, x1, y0, y1] = g.extent;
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

/// The canopy colour rule: brightest channel at most `max_value`, and green the
/// brightest channel. Transparent pixels are not canopy.
pub fn is_canopy(p: [u8; 4], max_value: u8) -> bool {
    let [r, g, b, a] = p;
    a >= 128 && g >= r && g >= b && g <= max_value
}

/// The canopy mask of an image: one flag per pixel, rows top to bottom.
#[derive(Clone, Debug, PartialEq)]
pub struct CanopyMask {
    width: u32,
    height: u32,
    canopy: Vec<bool>,
    georef: Georef,
}

impl CanopyMask {
    /// Classifies every pixel of `sat` with [`is_canopy`].
    pub fn new(sat: &Satellite, max_value: u8) -> CanopyMask {
        let (w, h) = sat.size();
        let canopy = (0..h)
            .flat_map(|j| (0..w).map(move |i| (i, j)))
            .map(|(i, j)| is_canopy(sat.pixel(i, j), max_value))
            .collect();
        CanopyMask {
            width: w,
            height: h,
            canopy,
            georef: sat.georef,
        }
    }

    /// The same mask under another georeference (same image size).
    pub fn with_georef(&self, georef: Georef) -> CanopyMask {
        CanopyMask {
            georef,
            ..self.clone()
        }
    }

    /// Share of the image's pixels that are canopy.
    pub fn fraction(&self) -> f64 {
        self.canopy.iter().filter(|&&c| c).count() as f64 / self.canopy.len() as f64
    }

    fn at(&self, i: i64, j: i64) -> bool {
        i >= 0
            && j >= 0
            && i < i64::from(self.width)
            && j < i64::from(self.height)
            && self.canopy[j as usize * self.width as usize + i as usize]
    }

    /// Whether `(x, y)` shows image (`None` if not) and, if so, whether a canopy pixel
    /// centre lies within `tolerance` metres of it.
    pub fn on_canopy(&self, x: f64, y: f64, tolerance: f64) -> Option<bool> {
        let (u, v) = self.georef.visible(x, y)?;
        let (su, sv) = self.georef.pixel_size();
        let r = (tolerance / su.min(sv)).ceil() as i64 + 1;
        let (ic, jc) = (u.floor() as i64, v.floor() as i64);
        let t2 = tolerance * tolerance;
        for j in jc - r..=jc + r {
            for i in ic - r..=ic + r {
                if self.at(i, j) {
                    let (px, py) = self.georef.to_world(i as f64 + 0.5, j as f64 + 0.5);
                    if (px - x).powi(2) + (py - y).powi(2) <= t2 {
                        return Some(true);
                    }
                }
            }
        }
        Some(false)
    }
}

/// Share of `points` on canopy (within `tolerance` m), among those that show image;
/// `None` when none does.
pub fn canopy_share(mask: &CanopyMask, points: &[(f64, f64)], tolerance: f64) -> Option<f64> {
    let (mut on, mut seen) = (0usize, 0usize);
    for &(x, y) in points {
        if let Some(c) = mask.on_canopy(x, y, tolerance) {
            seen += 1;
            on += c as usize;
        }
    }
    (seen > 0).then(|| on as f64 / seen as f64)
}

/// `n` uniform random points over the bounding box of `points` (ChaCha8 seeded with
/// `seed`); none when `points` has no finite point.
pub fn random_points(points: &[(f64, f64)], n: usize, seed: u64) -> Vec<(f64, f64)> {
    let fin = points.iter().filter(|p| p.0.is_finite() && p.1.is_finite());
    let Some(((x0, x1), (y0, y1))) = fin.fold(None, |acc: Option<((f64, f64), (f64, f64))>, p| {
        Some(match acc {
            None => ((p.0, p.0), (p.1, p.1)),
            Some(((a, b), (c, d))) => ((a.min(p.0), b.max(p.0)), (c.min(p.1), d.max(p.1))),
        })
    }) else {
        return Vec::new();
    };
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    (0..n)
        .map(|_| {
            let (a, b): (f64, f64) = (rng.random(), rng.random());
            (x0 + a * (x1 - x0), y0 + b * (y1 - y0))
        })
        .collect()
}

/// The canopy check of a map: the share of `landmarks` on canopy and the share of random
/// points over their bounding box (`(landmarks, random)`; `None` where no point shows
/// image).
pub fn canopy_shares(
    mask: &CanopyMask,
    landmarks: &[(f64, f64)],
    cfg: &CanopyConfig,
) -> (Option<f64>, Option<f64>) {
    let random = random_points(landmarks, cfg.random_points, cfg.seed);
    (
        canopy_share(mask, landmarks, cfg.tolerance_m),
        canopy_share(mask, &random, cfg.tolerance_m),
    )
}

/// Fills `canopy_share` and `canopy_share_random` of a run's summary from its final map.
pub fn score_summary(summary: &mut Summary, map: &[MapRow], mask: &CanopyMask, cfg: &CanopyConfig) {
    let points: Vec<(f64, f64)> = map.iter().map(|m| (m.x, m.y)).collect();
    let (on, random) = canopy_shares(mask, &points, cfg);
    summary.canopy_share = on;
    summary.canopy_share_random = random;
}

/// Squared Euclidean distance transform of a row or column (Felzenszwalb & Huttenlocher,
/// "Distance transforms of sampled functions", 2012): `d[q] = min_p (q − p)² + f[p]`.
fn edt_1d(f: &[f64], d: &mut [f64], v: &mut [usize], z: &mut [f64]) {
    let n = f.len();
    if n == 0 {
        return;
    }
    let sq = |q: usize| (q * q) as f64;
    let mut k = 0usize;
    v[0] = 0;
    z[0] = f64::NEG_INFINITY;
    z[1] = f64::INFINITY;
    for q in 1..n {
        let mut s;
        loop {
            let p = v[k];
            s = ((f[q] + sq(q)) - (f[p] + sq(p))) / (2.0 * (q as f64 - p as f64));
            if s <= z[k] && k > 0 {
                k -= 1;
            } else {
                break;
            }
        }
        k += 1;
        v[k] = q;
        z[k] = s;
        z[k + 1] = f64::INFINITY;
    }
    k = 0;
    for (q, dq) in d.iter_mut().enumerate().take(n) {
        while z[k + 1] < q as f64 {
            k += 1;
        }
        let p = v[k];
        *dq = (q as f64 - p as f64).powi(2) + f[p];
    }
}

impl CanopyMask {
    /// Distance (in pixels) from every pixel centre to the nearest canopy pixel centre,
    /// rows top to bottom; a large value everywhere when there is no canopy.
    pub fn distance_px(&self) -> Vec<f64> {
        let (w, h) = (self.width as usize, self.height as usize);
        const FAR: f64 = 1e20;
        let mut g: Vec<f64> = self.canopy.iter().map(|&c| if c { 0.0 } else { FAR }).collect();
        let n = w.max(h);
        let (mut f, mut d, mut v, mut z) = (vec![0.0; n], vec![0.0; n], vec![0usize; n], vec![0.0; n + 1]);
        for i in 0..w {
            for j in 0..h {
                f[j] = g[j * w + i];
            }
            edt_1d(&f[..h], &mut d[..h], &mut v, &mut z);
            for j in 0..h {
                g[j * w + i] = d[j];
            }
        }
        for j in 0..h {
            f[..w].copy_from_slice(&g[j * w..(j + 1) * w]);
            edt_1d(&f[..w], &mut d[..w], &mut v, &mut z);
            for (i, dv) in d[..w].iter().enumerate() {
                g[j * w + i] = dv.sqrt();
            }
        }
        g
    }
}

/// Mean distance to canopy above which a landmark counts as this far in the
/// georeference fit (m): spurious landmarks far from any tree do not steer it.
pub const FIT_CAP_M: f64 = 5.0;

/// A georeference tried by [`FitField::fit`]: `[plot.satellite]` with another rotation, the
/// extent shifted by `(dx, dy)` and scaled by `scale` about its centre.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct GeorefFit {
    pub rotation_deg: f64,
    pub dx: f64,
    pub dy: f64,
    pub scale: f64,
    /// Mean over the landmarks of the distance to the nearest canopy pixel, capped at
    /// [`FIT_CAP_M`] (m); landmarks off the image count as the cap.
    pub mean_distance_m: f64,
}

impl GeorefFit {
    /// The configuration this fit stands for.
    pub fn config(&self, base: &SatelliteConfig) -> SatelliteConfig {
        let [x0, x1, y0, y1] = base.extent;
        let (cx, cy) = ((x0 + x1) / 2.0, (y0 + y1) / 2.0);
        let (hx, hy) = ((x1 - x0) / 2.0 * self.scale, (y1 - y0) / 2.0 * self.scale);
        SatelliteConfig {
            rotation_deg: self.rotation_deg,
            extent: [
                cx + self.dx - hx,
                cx + self.dx + hx,
                cy + self.dy - hy,
                cy + self.dy + hy,
            ],
            ..base.clone()
        }
    }
}

/// The grid of a georeference search: half widths and steps of the rotation (degrees),
/// the offsets (m) and the scale.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FitGrid {
    pub rotation: (f64, f64),
    pub offset: (f64, f64),
    pub scale: (f64, f64),
}

impl FitGrid {
    /// The coarse search: ±5° by 0.5°, ±10 m by 1 m, ±4 % by 2 %.
    pub const COARSE: FitGrid = FitGrid {
        rotation: (5.0, 0.5),
        offset: (10.0, 1.0),
        scale: (0.04, 0.02),
    };
    /// The fine search around the coarse optimum: ±0.5° by 0.05°, ±1 m by 0.1 m,
    /// ±2 % by 0.5 %.
    pub const FINE: FitGrid = FitGrid {
        rotation: (0.5, 0.05),
        offset: (1.0, 0.1),
        scale: (0.02, 0.005),
    };
}

fn steps((half, step): (f64, f64)) -> Vec<f64> {
    let n = (half / step).round() as i64;
    (-n..=n).map(|k| k as f64 * step).collect()
}

/// The distance field a georeference fit scores candidates on: the distance (pixels)
/// from every pixel centre of the image to the nearest canopy pixel centre.
#[derive(Clone, Debug)]
pub struct FitField {
    width: u32,
    height: u32,
    dist: Vec<f64>,
}

impl FitField {
    pub fn new(mask: &CanopyMask) -> FitField {
        FitField {
            width: mask.width,
            height: mask.height,
            dist: mask.distance_px(),
        }
    }

    fn at(&self, i: usize, j: usize) -> f64 {
        let (w, h) = (self.width as usize, self.height as usize);
        self.dist[j.min(h - 1) * w + i.min(w - 1)]
    }

    /// Mean over `landmarks` of the distance to canopy (m, bilinear between pixel
    /// centres, capped at [`FIT_CAP_M`]; off the image: the cap) under the georeference
    /// `cand` (applied to `base`).
    pub fn score(&self, cand: &GeorefFit, landmarks: &[(f64, f64)], base: &SatelliteConfig) -> f64 {
        let g = Georef::new(&cand.config(base), self.width, self.height);
        let (su, sv) = g.pixel_size();
        let m_per_px = (su * sv).sqrt();
        let mut total = 0.0;
        for &(x, y) in landmarks {
            total += match g.visible(x, y) {
                Some((u, v)) => {
                    let (fu, fv) = ((u - 0.5).max(0.0), (v - 0.5).max(0.0));
                    let (i, j) = (fu.floor() as usize, fv.floor() as usize);
                    let (tu, tv) = (fu - i as f64, fv - j as f64);
                    let d = self.at(i, j) * (1.0 - tu) * (1.0 - tv)
                        + self.at(i + 1, j) * tu * (1.0 - tv)
                        + self.at(i, j + 1) * (1.0 - tu) * tv
                        + self.at(i + 1, j + 1) * tu * tv;
                    (d * m_per_px).min(FIT_CAP_M)
                }
                None => FIT_CAP_M,
            };
        }
        total / landmarks.len().max(1) as f64
    }

    /// Searches rotation, offset and scale of the georeference around `around` on
    /// `grid` for the smallest [`FitField::score`]. A candidate replaces the best so far
    /// only when strictly better (the start first, then the grid in the order rotation,
    /// dx, dy, scale, ascending).
    pub fn fit(
        &self,
        landmarks: &[(f64, f64)],
        base: &SatelliteConfig,
        around: &GeorefFit,
        grid: &FitGrid,
    ) -> GeorefFit {
        let mut best = GeorefFit {
            mean_distance_m: self.score(around, landmarks, base),
            ..*around
        };
        for dr in steps(grid.rotation) {
            for ddx in steps(grid.offset) {
                for ddy in steps(grid.offset) {
                    for ds in steps(grid.scale) {
                        let mut c = GeorefFit {
                            rotation_deg: around.rotation_deg + dr,
                            dx: around.dx + ddx,
                            dy: around.dy + ddy,
                            scale: around.scale + ds,
                            mean_distance_m: 0.0,
                        };
                        c.mean_distance_m = self.score(&c, landmarks, base);
                        if c.mean_distance_m < best.mean_distance_m {
                            best = c;
                        }
                    }
                }
            }
        }
        best
    }

    /// The coarse search ([`FitGrid::COARSE`]) around `start`, then the fine one
    /// ([`FitGrid::FINE`]) around its optimum; with `fixed_rotation` the rotation stays
    /// at `start`'s.
    pub fn fit_two_stage(
        &self,
        landmarks: &[(f64, f64)],
        base: &SatelliteConfig,
        start: &GeorefFit,
        fixed_rotation: bool,
    ) -> GeorefFit {
        let (mut coarse, mut fine) = (FitGrid::COARSE, FitGrid::FINE);
        if fixed_rotation {
            coarse.rotation.0 = 0.0;
            fine.rotation.0 = 0.0;
        }
        let c = self.fit(landmarks, base, start, &coarse);
        self.fit(landmarks, base, &c, &fine)
    }
}

/// The configured georeference as a [`GeorefFit`] starting point (no offset, scale 1).
pub fn unfitted(base: &SatelliteConfig) -> GeorefFit {
    GeorefFit {
        rotation_deg: base.rotation_deg,
        dx: 0.0,
        dy: 0.0,
        scale: 1.0,
        mean_distance_m: f64::INFINITY,
    }
}

#[cfg(test)]
mod tests {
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
    fn corners_uncovered_by_the_rotation_show_no_image() {
        let g = Georef::new(&cfg(), 580, 446);
        // Turned counter-clockwise, the picture leaves the lower right corner empty...
        assert!(g.visible(279.0, -79.0).is_none());
        // ...and the centre and outside the extent are as expected.
        assert!(g.visible(42.5, 107.5).is_some());
        assert!(g.visible(300.0, 100.0).is_none());
    }

    fn tiny(rgba: Vec<u8>, w: u32, h: u32) -> Vec<u8> {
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
    fn canopy_rule() {
        assert!(is_canopy([60, 66, 59, 255], 110)); // a crown
        assert!(!is_canopy([87, 134, 81, 255], 110)); // lawn: too bright
        assert!(!is_canopy([66, 88, 97, 255], 110)); // blue-grey shadow
        assert!(!is_canopy([90, 80, 70, 255], 110)); // brown
        assert!(!is_canopy([60, 66, 59, 0], 110)); // transparent
    }

    #[test]
    fn shares_count_pixels_within_the_tolerance() {
        // 10×10 image, no rotation, 1 m pixels over [0, 10]²; canopy in column 2 only.
        let mut rgba = vec![200u8; 10 * 10 * 4];
        for j in 0..10 {
            let k = (j * 10 + 2) * 4;
            rgba[k..k + 4].copy_from_slice(&[40, 80, 40, 255]);
        }
        for k in (3..rgba.len()).step_by(4) {
            rgba[k] = 255;
        }
        let c = SatelliteConfig {
            pixels: [10, 10],
            rotation_deg: 0.0,
            extent: [0.0, 10.0, 0.0, 10.0],
            ..cfg()
        };
        let sat = Satellite::from_png(Path::new("t.png"), tiny(rgba, 10, 10), &c).unwrap();
        let mask = CanopyMask::new(&sat, 110);
        assert!((mask.fraction() - 0.1).abs() < 1e-12);
        // Canopy pixel centres at x = 2.5.
        assert_eq!(mask.on_canopy(2.5, 4.5, 0.0), Some(true));
        assert_eq!(mask.on_canopy(2.5, 5.0, 0.0), Some(false));
        assert_eq!(mask.on_canopy(4.0, 4.5, 1.4), Some(false));
        assert_eq!(mask.on_canopy(4.0, 4.5, 1.5), Some(true));
        assert_eq!(mask.on_canopy(11.0, 5.0, 1.5), None);
        let share = canopy_share(&mask, &[(2.5, 1.0), (8.0, 1.0), (20.0, 1.0)], 1.0);
        assert_eq!(share, Some(0.5));
        // Random points over the bounding box: deterministic, inside it.
        let pts = [(0.0, 0.0), (10.0, 10.0)];
        let a = random_points(&pts, 1000, 7);
        assert_eq!(a, random_points(&pts, 1000, 7));
        assert!(a
            .iter()
            .all(|p| (0.0..=10.0).contains(&p.0) && (0.0..=10.0).contains(&p.1)));
        // A point is within 1 m of a canopy pixel centre (2.5, j + 0.5) when |x − 2.5| ≤
        // √0.75 and, partly, up to 1 m: about 0.19 of the square.
        let r = canopy_share(&mask, &a, 1.0).unwrap();
        assert!((r - 0.2).abs() < 0.04, "{r}");
    }

    #[test]
    fn distance_transform_is_euclidean() {
        let mut rgba = [200u8, 200, 200, 255].repeat(7 * 5);
        let k = (2 * 7 + 3) * 4; // pixel (3, 2)
        rgba[k..k + 4].copy_from_slice(&[40, 80, 40, 255]);
        let c = SatelliteConfig {
            pixels: [7, 5],
            rotation_deg: 0.0,
            extent: [0.0, 7.0, 0.0, 5.0],
            ..cfg()
        };
        let sat = Satellite::from_png(Path::new("t.png"), tiny(rgba, 7, 5), &c).unwrap();
        let d = CanopyMask::new(&sat, 110).distance_px();
        for j in 0..5 {
            for i in 0..7 {
                let want = ((i as f64 - 3.0).powi(2) + (j as f64 - 2.0).powi(2)).sqrt();
                assert!(
                    (d[j * 7 + i] - want).abs() < 1e-12,
                    "({i}, {j}): {}",
                    d[j * 7 + i]
                );
            }
        }
    }

    #[test]
    fn the_fit_recovers_a_known_shift() {
        // Single canopy pixels on a 40×40 image of 1 m pixels; landmarks at their centres
        // as seen through a georeference shifted by (2, −3) m: the fit finds the shift.
        let n = 40u32;
        let mut rgba = [200u8, 200, 200, 255].repeat((n * n) as usize);
        let centres = [(8, 9), (30, 7), (20, 20), (6, 31), (33, 28), (15, 25)];
        for &(i, j) in &centres {
            let k = ((j * n + i) * 4) as usize;
            rgba[k..k + 4].copy_from_slice(&[40, 80, 40, 255]);
        }
        let base = SatelliteConfig {
            pixels: [n, n],
            rotation_deg: 0.0,
            extent: [0.0, 40.0, 0.0, 40.0],
            ..cfg()
        };
        let sat = Satellite::from_png(Path::new("t.png"), tiny(rgba, n, n), &base).unwrap();
        let mask = CanopyMask::new(&sat, 110);
        let truth = GeorefFit {
            dx: 2.0,
            dy: -3.0,
            ..unfitted(&base)
        };
        let g = Georef::new(&truth.config(&base), n, n);
        let lms: Vec<(f64, f64)> = centres
            .iter()
            .map(|&(i, j)| g.to_world(f64::from(i) + 0.5, f64::from(j) + 0.5))
            .collect();
        let grid = FitGrid {
            rotation: (1.0, 0.5),
            offset: (4.0, 1.0),
            scale: (0.0, 0.01),
        };
        let fit = FitField::new(&mask).fit(&lms, &base, &unfitted(&base), &grid);
        assert_eq!(
            (fit.dx, fit.dy, fit.rotation_deg, fit.scale),
            (2.0, -3.0, 0.0, 1.0),
            "{fit:?}"
        );
        assert!(fit.mean_distance_m < 1e-9);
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
