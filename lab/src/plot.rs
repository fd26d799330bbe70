//! Minimal SVG line plots for the experiment's figures: a figure is a grid of panels, each with
//! axes (linear, or logarithmic in y), ticks, labelled lines or point markers, and a legend
//! beside the plot area, never on the data.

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
    /// Draw a marker at each point instead of a line through them.
    pub markers: bool,
    /// Thin and faint (context such as formation snapshots).
    pub faint: bool,
}

impl Line {
    pub fn new(label: impl Into<String>, points: Vec<(f64, f64)>, color: &str) -> Line {
        Line {
            label: label.into(),
            points,
            color: color.to_owned(),
            dashed: false,
            markers: false,
            faint: false,
        }
    }

    pub fn markers(mut self) -> Line {
        self.markers = true;
        self
    }

    pub fn faint(mut self) -> Line {
        self.faint = true;
        self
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
    /// Logarithmic y axis (points at or below zero are left out).
    pub log_y: bool,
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
    // A tick that rounds to zero is 0, not -0.0.
    let v = if v.abs() < 1e-9 * step { 0.0 } else { v };
    let t = format!("{v:.decimals$}");
    if t.starts_with('-') && t[1..].chars().all(|c| c == '0' || c == '.') {
        t[1..].to_owned()
    } else {
        t
    }
}

/// The legend column beside each panel's plot area.
const LEGEND_W: f64 = 160.0;

fn esc(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
}

impl Figure {
    pub fn to_svg(&self) -> String {
        let cols = self.columns.max(1);
        let rows = self.panels.len().div_ceil(cols).max(1);
        let (pw, ph) = (520.0 + LEGEND_W, 340.0);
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

/// A panel's plot area: where it is on the page and the data ranges it shows.
struct Area {
    ox: f64,
    oy: f64,
    /// Left and top margins, and the plot area's width and height.
    l: f64,
    t: f64,
    iw: f64,
    ih: f64,
    x0: f64,
    x1: f64,
    y0: f64,
    y1: f64,
    log_y: bool,
}

impl Area {
    /// The panel's data ranges (padded; whole decades in a log panel; one metre the same on
    /// both axes with `equal_aspect`) in its box on the page.
    fn of(p: &Panel, ox: f64, oy: f64, pw: f64, ph: f64) -> Area {
        let (l, r, t, b) = (70.0, 20.0 + LEGEND_W, 30.0, 50.0);
        let mut a = Area {
            ox,
            oy,
            l,
            t,
            iw: pw - l - r,
            ih: ph - t - b,
            x0: f64::INFINITY,
            x1: f64::NEG_INFINITY,
            y0: f64::INFINITY,
            y1: f64::NEG_INFINITY,
            log_y: p.log_y,
        };
        for line in &p.lines {
            for &(x, y) in &line.points {
                let y = a.ty(y);
                if x.is_finite() && y.is_finite() {
                    a.x0 = a.x0.min(x);
                    a.x1 = a.x1.max(x);
                    a.y0 = a.y0.min(y);
                    a.y1 = a.y1.max(y);
                }
            }
        }
        if !a.x0.is_finite() {
            (a.x0, a.x1, a.y0, a.y1) = (0.0, 1.0, 0.0, 1.0);
        }
        if a.x1 - a.x0 < 1e-12 {
            a.x1 = a.x0 + 1.0;
        }
        if a.y1 - a.y0 < 1e-12 {
            a.y0 -= 0.5;
            a.y1 += 0.5;
        }
        if p.log_y {
            // Whole decades.
            a.y0 = a.y0.floor();
            a.y1 = a.y1.ceil().max(a.y0 + 1.0);
        }
        let pad = if p.log_y { 0.0 } else { 0.05 * (a.y1 - a.y0) };
        a.y0 -= pad;
        a.y1 += pad;
        if p.equal_aspect {
            // Widen the smaller range so that one metre is the same length on both axes.
            let sx = (a.x1 - a.x0) / a.iw;
            let sy = (a.y1 - a.y0) / a.ih;
            if sx > sy {
                let c = 0.5 * (a.y0 + a.y1);
                a.y0 = c - 0.5 * sx * a.ih;
                a.y1 = c + 0.5 * sx * a.ih;
            } else {
                let c = 0.5 * (a.x0 + a.x1);
                a.x0 = c - 0.5 * sy * a.iw;
                a.x1 = c + 0.5 * sy * a.iw;
            }
        }
        a
    }

    /// In a log panel the y values are drawn as log10(y).
    fn ty(&self, y: f64) -> f64 {
        if !self.log_y {
            y
        } else if y > 0.0 {
            y.log10()
        } else {
            f64::NAN
        }
    }

    fn px(&self, x: f64) -> f64 {
        self.ox + self.l + (x - self.x0) / (self.x1 - self.x0) * self.iw
    }

    fn py(&self, y: f64) -> f64 {
        self.oy + self.t + (1.0 - (y - self.y0) / (self.y1 - self.y0)) * self.ih
    }
}

fn panel_svg(o: &mut String, p: &Panel, ox: f64, oy: f64, pw: f64, ph: f64) {
    let a = Area::of(p, ox, oy, pw, ph);
    axes(o, p, &a, ph);
    let mut legend_row = 0usize;
    for line in &p.lines {
        line_svg(o, line, &a);
        if !line.label.is_empty() {
            legend(o, line, &a, legend_row);
            legend_row += 1;
        }
    }
}

/// The box, the title, the ticks with their grid lines and the axis labels.
fn axes(o: &mut String, p: &Panel, a: &Area, ph: f64) {
    let (ox, oy, l, t, iw, ih) = (a.ox, a.oy, a.l, a.t, a.iw, a.ih);
    let (x0, x1, y0, y1) = (a.x0, a.x1, a.y0, a.y1);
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
            a.px(v),
            oy + t,
            oy + t + ih,
            oy + t + ih + 15.0,
            fmt_tick(v, xs)
        );
        v += xs;
    }
    let ys = if p.log_y { 1.0 } else { nice_step(y1 - y0, 5) };
    let mut v = (y0 / ys).ceil() * ys;
    while v <= y1 + 1e-9 * ys {
        let label = if p.log_y {
            format!("1e{}", v.round() as i64)
        } else {
            fmt_tick(v, ys)
        };
        let _ = writeln!(
            o,
            r##"<line x1="{1}" y1="{0}" x2="{2}" y2="{0}" stroke="#ddd"/><text x="{3}" y="{4}" font-size="11" text-anchor="end">{5}</text>"##,
            a.py(v),
            ox + l,
            ox + l + iw,
            ox + l - 5.0,
            a.py(v) + 4.0,
            label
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
}

fn dash_of(line: &Line) -> &'static str {
    if line.dashed {
        r#" stroke-dasharray="6,4""#
    } else {
        ""
    }
}

/// A line as a path (pen lifted over non-finite points), or its points as markers.
fn line_svg(o: &mut String, line: &Line, a: &Area) {
    let dash = dash_of(line);
    let (width, opacity) = if line.faint { (0.9, 0.5) } else { (1.4, 1.0) };
    if line.markers {
        for &(x, y) in &line.points {
            let y = a.ty(y);
            if x.is_finite() && y.is_finite() {
                let _ = writeln!(
                    o,
                    r#"<circle cx="{:.1}" cy="{:.1}" r="4" fill="white" stroke="{}" stroke-width="2"/>"#,
                    a.px(x),
                    a.py(y),
                    line.color
                );
            }
        }
        return;
    }
    let mut d = String::new();
    let mut pen_up = true;
    for &(x, y) in &line.points {
        let y = a.ty(y);
        if !(x.is_finite() && y.is_finite()) {
            pen_up = true;
            continue;
        }
        let _ = write!(
            d,
            "{}{:.1},{:.1} ",
            if pen_up { "M" } else { "L" },
            a.px(x),
            a.py(y)
        );
        pen_up = false;
    }
    let _ = writeln!(
        o,
        r#"<path d="{d}" fill="none" stroke="{}" stroke-width="{width}" stroke-opacity="{opacity}"{dash}/>"#,
        line.color
    );
}

/// Row `row` of the legend, which sits in its own column right of the plot area.
fn legend(o: &mut String, line: &Line, a: &Area, row: usize) {
    let dash = dash_of(line);
    let ly = a.oy + a.t + 10.0 + 15.0 * row as f64;
    let lx = a.ox + a.l + a.iw + 10.0;
    let mark = if line.markers {
        format!(
            r#"<circle cx="{}" cy="{}" r="4" fill="white" stroke="{}" stroke-width="2"/>"#,
            lx + 9.0,
            ly - 4.0,
            line.color
        )
    } else {
        format!(
            r#"<line x1="{lx}" y1="{0}" x2="{1}" y2="{0}" stroke="{2}" stroke-width="2"{dash}/>"#,
            ly - 4.0,
            lx + 18.0,
            line.color
        )
    };
    let _ = writeln!(
        o,
        r#"{mark}<text x="{}" y="{ly}" font-size="11">{}</text>"#,
        lx + 22.0,
        esc(&line.label)
    );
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

    #[test]
    fn ticks_never_read_minus_zero() {
        assert_eq!(fmt_tick(-0.0, 0.1), "0.0");
        assert_eq!(fmt_tick(-1e-17, 0.1), "0.0");
        assert_eq!(fmt_tick(-0.04, 0.1), "0.0");
        assert_eq!(fmt_tick(-0.2, 0.1), "-0.2");
        assert_eq!(fmt_tick(3.0, 1.0), "3");
    }

    #[test]
    fn a_log_panel_has_decade_ticks_and_leaves_out_non_positive_points() {
        let f = Figure {
            title: "log".into(),
            columns: 1,
            panels: vec![Panel {
                lines: vec![
                    Line::new(
                        "e",
                        vec![(0.0, 1.0), (1.0, 0.01), (2.0, 0.0), (3.0, 0.001)],
                        PALETTE[0],
                    ),
                    Line::new("start", vec![(0.0, 1.0)], PALETTE[1]).markers(),
                ],
                log_y: true,
                ..Panel::default()
            }],
        };
        let svg = f.to_svg();
        assert!(svg.contains(">1e-3<") && svg.contains(">1e0<"), "{svg}");
        assert!(svg.contains("<circle"));
        let start = svg.find("<path d=\"").unwrap() + 9;
        let d = &svg[start..start + svg[start..].find('"').unwrap()];
        assert_eq!(d.matches('M').count(), 2, "{d}");
    }
}
