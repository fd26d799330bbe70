//! Minimal SVG line plots for the experiment's figures: a figure is a grid of panels, each with
//! axes, ticks, labelled lines and a legend.

use std::fmt::Write;

pub const PALETTE: [&str; 8] = [
    "#1f77b4", "#d62728", "#2ca02c", "#ff7f0e", "#9467bd", "#8c564b", "#e377c2", "#17becf",
];

#[derive(Debug, Clone)]
pub struct Line {
    pub label: String,
    pub points: Vec<(f64, f64)>,
    pub color: String,
    pub dashed: bool,
}

impl Line {
    pub fn new(label: impl Into<String>, points: Vec<(f64, f64)>, color: &str) -> Line {
        Line {
            label: label.into(),
            points,
            color: color.to_owned(),
            dashed: false,
        }
    }

    pub fn dashed(mut self) -> Line {
        self.dashed = true;
        self
    }

    /// y against the step index.
    pub fn steps(label: impl Into<String>, y: &[f64], color: &str) -> Line {
        Line::new(
            label,
            y.iter().enumerate().map(|(k, v)| (k as f64, *v)).collect(),
            color,
        )
    }
}

#[derive(Debug, Clone, Default)]
pub struct Panel {
    pub title: String,
    pub xlabel: String,
    pub ylabel: String,
    pub lines: Vec<Line>,
    /// Same scale on both axes (trajectories).
    pub equal_aspect: bool,
}

#[derive(Debug, Clone)]
pub struct Figure {
    pub title: String,
    pub panels: Vec<Panel>,
    pub columns: usize,
}

fn nice_step(range: f64, target: usize) -> f64 {
    let raw = range / target.max(1) as f64;
    let mag = 10f64.powf(raw.log10().floor());
    let n = raw / mag;
    let m = if n < 1.5 {
        1.0
    } else if n < 3.0 {
        2.0
    } else if n < 7.0 {
        5.0
    } else {
        10.0
    };
    m * mag
}

fn fmt_tick(v: f64, step: f64) -> String {
    let decimals = if step >= 1.0 {
        0
    } else {
        (-step.log10().floor()) as usize
    };
    format!("{v:.decimals$}")
}

fn esc(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
}

impl Figure {
    pub fn to_svg(&self) -> String {
        let cols = self.columns.max(1);
        let rows = self.panels.len().div_ceil(cols).max(1);
        let (pw, ph) = (520.0, 340.0);
        let (w, h) = (pw * cols as f64, ph * rows as f64 + 40.0);
        let mut o = String::new();
        let _ = writeln!(
            o,
            r#"<svg xmlns="http://www.w3.org/2000/svg" width="{w}" height="{h}" viewBox="0 0 {w} {h}" font-family="sans-serif">"#
        );
        let _ = writeln!(o, r#"<rect width="{w}" height="{h}" fill="white"/>"#);
        let _ = writeln!(
            o,
            r#"<text x="{}" y="26" font-size="18" text-anchor="middle">{}</text>"#,
            w / 2.0,
            esc(&self.title)
        );
        for (n, p) in self.panels.iter().enumerate() {
            let ox = (n % cols) as f64 * pw;
            let oy = 40.0 + (n / cols) as f64 * ph;
            panel_svg(&mut o, p, ox, oy, pw, ph);
        }
        o.push_str("</svg>\n");
        o
    }
}

fn panel_svg(o: &mut String, p: &Panel, ox: f64, oy: f64, pw: f64, ph: f64) {
    let (l, r, t, b) = (70.0, 20.0, 30.0, 50.0);
    let (mut x0, mut x1, mut y0, mut y1) = (
        f64::INFINITY,
        f64::NEG_INFINITY,
        f64::INFINITY,
        f64::NEG_INFINITY,
    );
    for line in &p.lines {
        for &(x, y) in &line.points {
            if x.is_finite() && y.is_finite() {
                x0 = x0.min(x);
                x1 = x1.max(x);
                y0 = y0.min(y);
                y1 = y1.max(y);
            }
        }
    }
    if !x0.is_finite() {
        (x0, x1, y0, y1) = (0.0, 1.0, 0.0, 1.0);
    }
    if x1 - x0 < 1e-12 {
        x1 = x0 + 1.0;
    }
    if y1 - y0 < 1e-12 {
        y0 -= 0.5;
        y1 += 0.5;
    }
    let pad = 0.05 * (y1 - y0);
    y0 -= pad;
    y1 += pad;
    let (iw, ih) = (pw - l - r, ph - t - b);
    if p.equal_aspect {
        // Widen the smaller range so that one metre is the same length on both axes.
        let sx = (x1 - x0) / iw;
        let sy = (y1 - y0) / ih;
        if sx > sy {
            let c = 0.5 * (y0 + y1);
            y0 = c - 0.5 * sx * ih;
            y1 = c + 0.5 * sx * ih;
        } else {
            let c = 0.5 * (x0 + x1);
            x0 = c - 0.5 * sy * iw;
            x1 = c + 0.5 * sy * iw;
        }
    }
    let px = |x: f64| ox + l + (x - x0) / (x1 - x0) * iw;
    let py = |y: f64| oy + t + (1.0 - (y - y0) / (y1 - y0)) * ih;
    let _ = writeln!(
        o,
        r##"<rect x="{}" y="{}" width="{iw}" height="{ih}" fill="none" stroke="#444"/>"##,
        ox + l,
        oy + t
    );
    let _ = writeln!(
        o,
        r#"<text x="{}" y="{}" font-size="14" text-anchor="middle">{}</text>"#,
        ox + l + iw / 2.0,
        oy + t - 10.0,
        esc(&p.title)
    );
    let xs = nice_step(x1 - x0, 6);
    let mut v = (x0 / xs).ceil() * xs;
    while v <= x1 + 1e-9 * xs {
        let _ = writeln!(
            o,
            r##"<line x1="{0}" y1="{1}" x2="{0}" y2="{2}" stroke="#ddd"/><text x="{0}" y="{3}" font-size="11" text-anchor="middle">{4}</text>"##,
            px(v),
            oy + t,
            oy + t + ih,
            oy + t + ih + 15.0,
            fmt_tick(v, xs)
        );
        v += xs;
    }
    let ys = nice_step(y1 - y0, 5);
    let mut v = (y0 / ys).ceil() * ys;
    while v <= y1 + 1e-9 * ys {
        let _ = writeln!(
            o,
            r##"<line x1="{1}" y1="{0}" x2="{2}" y2="{0}" stroke="#ddd"/><text x="{3}" y="{4}" font-size="11" text-anchor="end">{5}</text>"##,
            py(v),
            ox + l,
            ox + l + iw,
            ox + l - 5.0,
            py(v) + 4.0,
            fmt_tick(v, ys)
        );
        v += ys;
    }
    let _ = writeln!(
        o,
        r#"<text x="{}" y="{}" font-size="12" text-anchor="middle">{}</text>"#,
        ox + l + iw / 2.0,
        oy + ph - 12.0,
        esc(&p.xlabel)
    );
    let _ = writeln!(
        o,
        r#"<text transform="translate({},{}) rotate(-90)" font-size="12" text-anchor="middle">{}</text>"#,
        ox + 16.0,
        oy + t + ih / 2.0,
        esc(&p.ylabel)
    );
    for (n, line) in p.lines.iter().enumerate() {
        let mut d = String::new();
        let mut pen_up = true;
        for &(x, y) in &line.points {
            if !(x.is_finite() && y.is_finite()) {
                pen_up = true;
                continue;
            }
            let _ = write!(
                d,
                "{}{:.1},{:.1} ",
                if pen_up { "M" } else { "L" },
                px(x),
                py(y)
            );
            pen_up = false;
        }
        let dash = if line.dashed {
            r#" stroke-dasharray="6,4""#
        } else {
            ""
        };
        let _ = writeln!(
            o,
            r#"<path d="{d}" fill="none" stroke="{}" stroke-width="1.4"{dash}/>"#,
            line.color
        );
        let ly = oy + t + 14.0 + 14.0 * n as f64;
        let lx = ox + l + iw - 130.0;
        let _ = writeln!(
            o,
            r#"<line x1="{lx}" y1="{0}" x2="{1}" y2="{0}" stroke="{2}" stroke-width="2"{dash}/><text x="{3}" y="{4}" font-size="11">{5}</text>"#,
            ly - 4.0,
            lx + 18.0,
            line.color,
            lx + 22.0,
            ly,
            esc(&line.label)
        );
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn renders_lines_and_labels() {
        let f = Figure {
            title: "t <1>".into(),
            columns: 2,
            panels: vec![Panel {
                title: "p".into(),
                lines: vec![Line::steps("a", &[0.0, 1.0, f64::NAN, 2.0], PALETTE[0]).dashed()],
                ..Panel::default()
            }],
        };
        let svg = f.to_svg();
        assert!(svg.starts_with("<svg") && svg.trim_end().ends_with("</svg>"));
        assert!(svg.contains("t &lt;1&gt;") && svg.contains("stroke-dasharray"));
        // The NaN breaks the line into two pieces: two move-tos and one line-to.
        let start = svg.find("<path d=\"").unwrap() + 9;
        let d = &svg[start..start + svg[start..].find('"').unwrap()];
        assert_eq!(d.matches('M').count(), 2, "{d}");
        assert_eq!(d.matches('L').count(), 1, "{d}");
    }
}
