//! A line chart as SVG: series over a shared x axis, with shaded bands (faults) behind them, axes with ticks, and a
//! legend. SVG is text that browsers, the docs and the review pages all draw, and its labels are the browser's to
//! lay out, so a chart is a few dozen elements written here rather than a plotting library with a font
//! rasteriser behind it.

use std::fmt::Write;

/// One line: its name in the legend, its colour, and its points (a gap where `y` is `None`).
pub struct Series {
    pub name: String,
    pub colour: &'static str,
    pub points: Vec<(f64, Option<f64>)>,
}

/// A shaded stretch of x (a fault), its colour, and its name in the legend.
pub struct Band {
    pub from: f64,
    pub to: f64,
    pub colour: &'static str,
    pub name: &'static str,
}

pub struct LineChart {
    pub title: String,
    pub x_label: String,
    pub y_label: String,
    pub series: Vec<Series>,
    pub bands: Vec<Band>,
}

/// Round tick steps (1, 2 or 5 × 10ⁿ) giving about `count` ticks over `span`.
fn tick_step(span: f64, count: f64) -> f64 {
    let raw = (span / count).max(1e-12);
    let magnitude = 10f64.powf(raw.log10().floor());
    [1.0, 2.0, 5.0, 10.0]
        .into_iter()
        .map(|m| m * magnitude)
        .find(|s| *s >= raw)
        .unwrap_or(10.0 * magnitude)
}

fn escape(text: &str) -> String {
    text.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
}

impl LineChart {
    pub fn to_svg(&self, width: f64, height: f64) -> String {
        let (left, right, top, bottom) = (64.0, 220.0, 36.0, 48.0);
        let (pw, ph) = (width - left - right, height - top - bottom);
        let xs = self
            .series
            .iter()
            .flat_map(|s| s.points.iter().map(|p| p.0));
        let ys = self
            .series
            .iter()
            .flat_map(|s| s.points.iter().filter_map(|p| p.1));
        let (x0, x1) = xs.fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), x| {
            (a.min(x), b.max(x))
        });
        let (y0, y1) = ys
            .filter(|y| y.is_finite())
            .fold((0f64, f64::NEG_INFINITY), |(a, b), y| (a.min(y), b.max(y)));
        let (x0, x1) = if x0.is_finite() && x1 > x0 {
            (x0, x1)
        } else {
            (0.0, 1.0)
        };
        let y1 = if y1.is_finite() && y1 > y0 {
            y1 * 1.05
        } else {
            y0 + 1.0
        };
        let sx = |x: f64| left + (x - x0) / (x1 - x0) * pw;
        let sy = |y: f64| top + ph - (y.clamp(y0, y1) - y0) / (y1 - y0) * ph;
        let mut svg = String::new();
        let _ = write!(
            svg,
            r#"<svg xmlns="http://www.w3.org/2000/svg" width="{width}" height="{height}" viewBox="0 0 {width} {height}" font-family="sans-serif" font-size="12">"#
        );
        let _ = write!(
            svg,
            r##"<rect width="100%" height="100%" fill="#fff"/><text x="{}" y="20" font-size="14" font-weight="bold">{}</text>"##,
            left,
            escape(&self.title)
        );
        for band in &self.bands {
            let (a, b) = (sx(band.from.max(x0)), sx(band.to.min(x1)));
            let _ = write!(
                svg,
                r#"<rect x="{a:.1}" y="{top}" width="{:.1}" height="{ph}" fill="{}" fill-opacity="0.25"/>"#,
                (b - a).max(1.0),
                band.colour
            );
        }
        // Axes and ticks.
        let _ = write!(
            svg,
            r##"<path d="M{left} {top} V{} H{}" fill="none" stroke="#333"/>"##,
            top + ph,
            left + pw
        );
        let step = tick_step(x1 - x0, 8.0);
        let mut x = (x0 / step).ceil() * step;
        while x <= x1 + 1e-9 {
            let _ = write!(
                svg,
                r##"<line x1="{0:.1}" x2="{0:.1}" y1="{1}" y2="{2}" stroke="#333"/><text x="{0:.1}" y="{3}" text-anchor="middle">{4}</text>"##,
                sx(x),
                top + ph,
                top + ph + 4.0,
                top + ph + 17.0,
                format_tick(x, step)
            );
            x += step;
        }
        let step = tick_step(y1 - y0, 6.0);
        let mut y = (y0 / step).ceil() * step;
        while y <= y1 + 1e-9 {
            let _ = write!(
                svg,
                r##"<line x1="{0}" x2="{1}" y1="{2:.1}" y2="{2:.1}" stroke="#ddd"/><text x="{3}" y="{4:.1}" text-anchor="end">{5}</text>"##,
                left,
                left + pw,
                sy(y),
                left - 6.0,
                sy(y) + 4.0,
                format_tick(y, step)
            );
            y += step;
        }
        let _ = write!(
            svg,
            r#"<text x="{}" y="{}" text-anchor="middle">{}</text><text transform="translate(16 {}) rotate(-90)" text-anchor="middle">{}</text>"#,
            left + pw / 2.0,
            height - 10.0,
            escape(&self.x_label),
            top + ph / 2.0,
            escape(&self.y_label)
        );
        for s in &self.series {
            let mut d = String::new();
            let mut pen_down = false;
            for &(x, y) in &s.points {
                match y.filter(|y| y.is_finite()) {
                    Some(y) => {
                        let _ = write!(
                            d,
                            "{}{:.1} {:.1}",
                            if pen_down { " L" } else { " M" },
                            sx(x),
                            sy(y)
                        );
                        pen_down = true;
                    }
                    None => pen_down = false,
                }
            }
            let _ = write!(
                svg,
                r#"<path d="{}" fill="none" stroke="{}" stroke-width="1.4"/>"#,
                d.trim(),
                s.colour
            );
        }
        // The legend: the series, then the bands.
        let mut ly = top + 8.0;
        let lx = left + pw + 14.0;
        for s in &self.series {
            let _ = write!(
                svg,
                r#"<line x1="{lx}" x2="{}" y1="{ly}" y2="{ly}" stroke="{}" stroke-width="2.5"/><text x="{}" y="{}">{}</text>"#,
                lx + 18.0,
                s.colour,
                lx + 24.0,
                ly + 4.0,
                escape(&s.name)
            );
            ly += 18.0;
        }
        let mut named: Vec<(&str, &str)> = Vec::new();
        for b in &self.bands {
            if !named.iter().any(|n| n.0 == b.name) {
                named.push((b.name, b.colour));
            }
        }
        for (name, colour) in named {
            let _ = write!(
                svg,
                r#"<rect x="{lx}" y="{}" width="18" height="10" fill="{colour}" fill-opacity="0.35"/><text x="{}" y="{}">{}</text>"#,
                ly - 5.0,
                lx + 24.0,
                ly + 4.0,
                escape(name)
            );
            ly += 18.0;
        }
        svg.push_str("</svg>\n");
        svg
    }
}

fn format_tick(value: f64, step: f64) -> String {
    let decimals = if step >= 1.0 {
        0
    } else {
        (-step.log10().floor()) as usize
    };
    format!("{value:.decimals$}")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_chart_draws_each_series_with_its_gaps_and_its_bands() {
        let chart = LineChart {
            title: "a & b".into(),
            x_label: "time (s)".into(),
            y_label: "mm".into(),
            series: vec![Series {
                name: "truth".into(),
                colour: "#000",
                points: vec![
                    (0.0, Some(1.0)),
                    (1.0, Some(2.0)),
                    (2.0, None),
                    (3.0, Some(0.5)),
                ],
            }],
            bands: vec![Band {
                from: 1.5,
                to: 2.5,
                colour: "#f80",
                name: "EM dropout",
            }],
        };
        let svg = chart.to_svg(600.0, 300.0);
        assert!(svg.starts_with("<svg") && svg.trim_end().ends_with("</svg>"));
        assert!(svg.contains("a &amp; b"));
        // Two pieces of line: the gap lifts the pen.
        let path = svg.split("stroke=\"#000\"").next().unwrap();
        let d = path.rsplit("d=\"").next().unwrap();
        assert_eq!(d.matches('M').count(), 2, "{d}");
        assert!(svg.contains("EM dropout"));
        assert_eq!(tick_step(10.0, 8.0), 2.0);
        assert_eq!(tick_step(0.9, 6.0), 0.2);
    }
}
