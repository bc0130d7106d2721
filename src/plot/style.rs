//! Colours: one fixed colour per association method, the same in every plot, from the
//! Okabe–Ito palette (distinguishable with the common colour-vision deficiencies).

use plotters::style::RGBColor;

/// The Okabe–Ito colours and the neutral greys of the plots.
pub mod palette {
    use plotters::style::RGBColor;

    pub const BLACK: RGBColor = RGBColor(0, 0, 0);
    pub const ORANGE: RGBColor = RGBColor(230, 159, 0);
    pub const SKY_BLUE: RGBColor = RGBColor(86, 180, 233);
    pub const GREEN: RGBColor = RGBColor(0, 158, 115);
    pub const YELLOW: RGBColor = RGBColor(240, 228, 66);
    pub const BLUE: RGBColor = RGBColor(0, 114, 178);
    pub const VERMILION: RGBColor = RGBColor(213, 94, 0);
    pub const PURPLE: RGBColor = RGBColor(204, 121, 167);
    pub const GREY: RGBColor = RGBColor(110, 110, 110);
}

pub(crate) const TEXT: RGBColor = RGBColor(25, 25, 25);
pub(crate) const AXIS: RGBColor = RGBColor(60, 60, 60);
pub(crate) const GRID: RGBColor = RGBColor(222, 222, 222);
pub(crate) const GRID_MINOR: RGBColor = RGBColor(240, 240, 240);
pub(crate) const LEGEND_BORDER: RGBColor = RGBColor(170, 170, 170);

/// The colour of a known method (`None` for other names).
pub fn method_color(name: &str) -> Option<RGBColor> {
    Some(match name.to_ascii_lowercase().as_str() {
        "ocdjcbb" => palette::BLUE,
        "jcbb" => palette::VERMILION,
        "scnn" => palette::GREEN,
        "icnn" => palette::PURPLE,
        _ => return None,
    })
}

/// Colours for methods without a fixed one, in order of appearance.
pub const EXTRA_COLORS: [RGBColor; 5] = [
    palette::ORANGE,
    palette::SKY_BLUE,
    RGBColor(136, 34, 85),
    RGBColor(68, 170, 153),
    RGBColor(153, 153, 51),
];

/// The method's name as the paper spells it (upper case for the known methods).
pub fn display_name(name: &str) -> String {
    if method_color(name).is_some() {
        name.to_ascii_uppercase()
    } else {
        name.to_string()
    }
}

/// `c` mixed with white: `t = 0` is `c`, `t = 1` is white.
pub fn tint(c: RGBColor, t: f64) -> RGBColor {
    let t = t.clamp(0.0, 1.0);
    let m = |v: u8| (f64::from(v) + (255.0 - f64::from(v)) * t).round() as u8;
    RGBColor(m(c.0), m(c.1), m(c.2))
}

/// `c` mixed with black: `t = 0` is `c`, `t = 1` is black.
pub fn shade(c: RGBColor, t: f64) -> RGBColor {
    let t = t.clamp(0.0, 1.0);
    let m = |v: u8| (f64::from(v) * (1.0 - t)).round() as u8;
    RGBColor(m(c.0), m(c.1), m(c.2))
}

/// Relative luminance (0 black … 1 white), to pick legible text colours on fills.
pub(crate) fn luminance(c: RGBColor) -> f64 {
    (0.2126 * f64::from(c.0) + 0.7152 * f64::from(c.1) + 0.0722 * f64::from(c.2)) / 255.0
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn known_methods_have_distinct_fixed_colours() {
        let c: Vec<RGBColor> = ["ocdjcbb", "jcbb", "scnn", "icnn"]
            .iter()
            .map(|m| method_color(m).expect("known"))
            .collect();
        for i in 0..c.len() {
            for j in 0..i {
                assert_ne!(c[i], c[j]);
            }
            assert!(!EXTRA_COLORS.contains(&c[i]));
        }
        assert_eq!(method_color("OCDJCBB"), method_color("ocdjcbb"));
        assert_eq!(method_color("mine"), None);
        assert_eq!(display_name("jcbb"), "JCBB");
        assert_eq!(display_name("my-method"), "my-method");
    }

    #[test]
    fn tint_and_shade_reach_white_and_black() {
        assert_eq!(tint(palette::BLUE, 0.0), palette::BLUE);
        assert_eq!(tint(palette::BLUE, 1.0), RGBColor(255, 255, 255));
        assert_eq!(shade(palette::BLUE, 1.0), RGBColor(0, 0, 0));
        assert!(luminance(tint(palette::BLUE, 0.5)) > luminance(palette::BLUE));
    }
}
