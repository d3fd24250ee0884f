//! A small hand-written SVG writer for closed-loop relay-network simulations.
//!
//! [`network_svg`] draws one panel per chosen frame: users as triangles coloured by the UAV
//! they first hop to (grey: straight to the base), the base station as a black square, each
//! UAV's path from t = 0 to the panel's time, and the routes `s → next(s)` as arrows. With
//! capacities ([`NetworkFrame::capacities`]) each UAV is labelled `load/capacity` and ringed
//! in red where it is full. [`network_svg_labelled`] draws the same picture with other names,
//! e.g. for dynamic clustering (points, facilities, no base), and [`network_svg_with_zones`]
//! adds no-fly zones (hatched red, under the network).
//! [`lyapunov_svg`] plots `𝒱(t)` (linear axis) above `‖F(t)‖` (log axis, decades).
//! Both return a complete, standalone SVG document.
//!
//! Why hand-written rather than a plotting crate: plotters 0.3.7 with its SVG backend was
//! tried on both pictures (a 100-line prototype of the 𝒱(t)/‖F‖ plot and of one network
//! panel). The two-axis plot comes out as well as here, but the network panels do not: its
//! backend writes a fixed set of tags with styling attributes only, so it has no `class`
//! on a marker (by which the tests find the users, UAVs, base and full UAVs of a picture),
//! no `<marker>` arrowheads (each arrow became a hand-computed triangle in
//! data units), no halo behind a `load/capacity` label, and its mesh alone writes some 220
//! `<line>` elements per panel (28 kB for a panel of three users). Drawing the panels
//! still needs the same layout code (shared axes, first-hop colours, paths so far,
//! legends), so the crate would add a dependency without removing much of this module.
//!
//! ```
//! use parasdm::render::svg::{lyapunov_svg, network_svg, NetworkFrame};
//! // one user → UAV → base, two frames
//! let frame = |t: f64| NetworkFrame {
//!     t, users: vec![[0.0, 0.0]], uavs: vec![[t, 1.0]], base: Some([0.0, 3.0]),
//!     next: vec![Some(1), Some(2), None], free_energy: 2.0 - t, capacities: vec![[1.0, 1.0]],
//! };
//! let svg = network_svg(&[frame(0.0), frame(1.0)], &[0, 1]);
//! assert!(svg.starts_with("<svg") && svg.trim_end().ends_with("</svg>"));
//! assert_eq!(svg.matches("class=\"user\"").count(), 2); // one user, two panels
//! assert_eq!(svg.matches("class=\"full\"").count(), 2); // the UAV is full in both
//! let plot = lyapunov_svg(&[0.0, 1.0], &[2.0, 1.0], &[1.0, 1e-3]);
//! assert!(plot.contains("‖F(t)‖"));
//! ```

use std::fmt::Write;

use crate::model::exclusion::Zone;

/// The network at one time, as plain positions.
#[derive(Debug, Clone, PartialEq)]
pub struct NetworkFrame {
    /// Time.
    pub t: f64,
    /// User positions (states `0..n`).
    pub users: Vec<[f64; 2]>,
    /// UAV positions (states `n..n+k`).
    pub uavs: Vec<[f64; 2]>,
    /// Base position (state `n+k`); `None` draws no base (e.g. clustering's sink).
    pub base: Option<[f64; 2]>,
    /// Next state of every state (`None` at the base).
    pub next: Vec<Option<usize>>,
    /// `𝒱` at this time.
    pub free_energy: f64,
    /// `[load, capacity]` of every UAV (expected inflow and its bound), or empty without
    /// capacities.
    pub capacities: Vec<[f64; 2]>,
}

/// What the two kinds of marker of [`network_svg_labelled`] are called in its legend.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Labels {
    /// The sources (triangles), e.g. "user".
    pub source: &'static str,
    /// The relays (numbered circles), e.g. "UAV".
    pub relay: &'static str,
}

impl Labels {
    /// Users, UAVs and a base station ([`network_svg`]).
    pub const UAV: Labels = Labels {
        source: "user",
        relay: "UAV",
    };
    /// Points and facilities (dynamic clustering / coverage).
    pub const CLUSTERING: Labels = Labels {
        source: "point",
        relay: "facility",
    };
}

/// A UAV counts as full when its load is within this fraction of its capacity.
const FULL: f64 = 1e-3;

/// Colours of UAV 1, 2, … (cycled).
const PALETTE: [&str; 8] = [
    "#1f77b4", "#d62728", "#2ca02c", "#ff7f0e", "#9467bd", "#8c564b", "#e377c2", "#17becf",
];
const DIRECT: &str = "#7f7f7f";
const PANEL: f64 = 340.0;
const MARGIN: f64 = 48.0;

fn colour(j: usize) -> &'static str {
    PALETTE[j % PALETTE.len()]
}

/// `x` with one decimal, without a trailing `.0`.
fn label_1(x: f64) -> String {
    let s = format!("{x:.1}");
    s.strip_suffix(".0").map_or(s.clone(), str::to_string)
}

/// About 5 "nice" ticks covering `[lo, hi]` (steps of 1, 2 or 5 × 10ᵏ).
fn ticks(lo: f64, hi: f64) -> Vec<f64> {
    let span = hi - lo;
    if !(span > 0.0 && span.is_finite()) {
        return vec![lo];
    }
    let raw = span / 5.0;
    let mag = 10f64.powf(raw.log10().floor());
    let step = [1.0, 2.0, 5.0, 10.0]
        .iter()
        .map(|m| m * mag)
        .find(|s| *s >= raw)
        .unwrap_or(10.0 * mag);
    let first = (lo / step).ceil() as i64;
    let last = (hi / step).floor() as i64;
    (first..=last).map(|i| i as f64 * step).collect()
}

fn label(x: f64) -> String {
    if x == 0.0 {
        "0".into()
    } else if x.abs() >= 1e4 || x.abs() < 1e-2 {
        format!("{x:.1e}")
    } else {
        let s = format!("{x:.3}");
        s.trim_end_matches('0').trim_end_matches('.').to_string()
    }
}

/// A rectangle `[x0, x0 + w] × [y0, y0 + h]` in pixels showing data `[lo, hi]` (x, y).
struct Axes {
    x0: f64,
    y0: f64,
    w: f64,
    h: f64,
    lo: [f64; 2],
    hi: [f64; 2],
}

impl Axes {
    fn px(&self, p: [f64; 2]) -> (f64, f64) {
        let fx = (p[0] - self.lo[0]) / (self.hi[0] - self.lo[0]);
        let fy = (p[1] - self.lo[1]) / (self.hi[1] - self.lo[1]);
        (self.x0 + fx * self.w, self.y0 + (1.0 - fy) * self.h)
    }

    /// Frame, ticks, tick labels; `log_y` labels y ticks as powers of ten.
    fn draw(&self, out: &mut String, x_label: &str, y_label: &str, log_y: bool) {
        let _ = write!(
            out,
            r##"<rect x="{:.1}" y="{:.1}" width="{:.1}" height="{:.1}" fill="none" stroke="#333"/>"##,
            self.x0, self.y0, self.w, self.h
        );
        for x in ticks(self.lo[0], self.hi[0]) {
            let (px, _) = self.px([x, self.lo[1]]);
            let yb = self.y0 + self.h;
            let _ = write!(
                out,
                r##"<line x1="{px:.1}" y1="{yb:.1}" x2="{px:.1}" y2="{:.1}" stroke="#333"/><text x="{px:.1}" y="{:.1}" text-anchor="middle">{}</text>"##,
                yb + 4.0,
                yb + 16.0,
                label(x)
            );
        }
        let y_ticks = if log_y {
            (self.lo[1].ceil() as i64..=self.hi[1].floor() as i64)
                .map(|k| k as f64)
                .collect()
        } else {
            ticks(self.lo[1], self.hi[1])
        };
        for y in y_ticks {
            let (_, py) = self.px([self.lo[0], y]);
            let text = if log_y { format!("1e{y}") } else { label(y) };
            let _ = write!(
                out,
                r##"<line x1="{:.1}" y1="{py:.1}" x2="{:.1}" y2="{py:.1}" stroke="#333"/><line x1="{:.1}" y1="{py:.1}" x2="{:.1}" y2="{py:.1}" stroke="#ddd"/><text x="{:.1}" y="{:.1}" text-anchor="end">{text}</text>"##,
                self.x0 - 4.0,
                self.x0,
                self.x0,
                self.x0 + self.w,
                self.x0 - 6.0,
                py + 4.0,
            );
        }
        let _ = write!(
            out,
            r#"<text x="{:.1}" y="{:.1}" text-anchor="middle">{x_label}</text><text transform="translate({:.1},{:.1}) rotate(-90)" text-anchor="middle">{y_label}</text>"#,
            self.x0 + self.w / 2.0,
            self.y0 + self.h + 32.0,
            self.x0 - 36.0,
            self.y0 + self.h / 2.0
        );
    }
}

fn document(width: f64, height: f64, body: &str) -> String {
    format!(
        r##"<svg xmlns="http://www.w3.org/2000/svg" width="{width:.0}" height="{height:.0}" viewBox="0 0 {width:.0} {height:.0}" font-family="sans-serif" font-size="11">
<defs><marker id="arrow" viewBox="0 0 10 10" refX="9" refY="5" markerWidth="5" markerHeight="5" orient="auto-start-reverse"><path d="M0,0 L10,5 L0,10 z" fill="context-stroke"/></marker><marker id="arrow-k" viewBox="0 0 10 10" refX="9" refY="5" markerWidth="5" markerHeight="5" orient="auto-start-reverse"><path d="M0,0 L10,5 L0,10 z" fill="#555"/></marker><pattern id="hatch" width="6" height="6" patternUnits="userSpaceOnUse" patternTransform="rotate(45)"><line x1="0" y1="0" x2="0" y2="6" stroke="#c0392b" stroke-width="1.5"/></pattern></defs>
<rect width="100%" height="100%" fill="white"/>
{body}
</svg>
"##
    )
}

/// The UAV a state's traffic first reaches (`None`: straight to the base).
fn first_uav(frame: &NetworkFrame, s: usize) -> Option<usize> {
    let n = frame.users.len();
    frame
        .next
        .get(s)
        .copied()
        .flatten()
        .and_then(|t| (t >= n && t < n + frame.uavs.len()).then(|| t - n))
}

/// A no-fly zone in `axes`: hatched red, outlined (clipped to nothing outside the panel:
/// zones are drawn whole, under the markers).
fn draw_zone(out: &mut String, axes: &Axes, zone: &Zone) {
    const STYLE: &str =
        r##"fill="url(#hatch)" fill-opacity="0.5" stroke="#c0392b" stroke-width="1.2""##;
    match zone {
        Zone::Disc { centre, radius } => {
            let (x, y) = axes.px(*centre);
            let r = axes.px([centre[0] + radius, centre[1]]).0 - x;
            let _ = write!(
                out,
                r#"<circle class="zone" cx="{x:.1}" cy="{y:.1}" r="{r:.1}" {STYLE}/>"#
            );
        }
        Zone::Polygon { vertices } => {
            let points: Vec<String> = vertices
                .iter()
                .map(|v| {
                    let (x, y) = axes.px(*v);
                    format!("{x:.1},{y:.1}")
                })
                .collect();
            let _ = write!(
                out,
                r#"<polygon class="zone" points="{}" {STYLE}/>"#,
                points.join(" ")
            );
        }
    }
}

/// One panel per entry of `panels` (indices into `frames`, out-of-range ones skipped), all on
/// the same axes, plus a legend. See the module docs.
pub fn network_svg(frames: &[NetworkFrame], panels: &[usize]) -> String {
    network_svg_labelled(frames, panels, Labels::UAV)
}

/// [`network_svg`] with the legend's names taken from `labels`.
pub fn network_svg_labelled(frames: &[NetworkFrame], panels: &[usize], labels: Labels) -> String {
    network_svg_with_zones(frames, panels, labels, &[])
}

/// [`network_svg_labelled`] with no-fly `zones` drawn in every panel (`class="zone"`).
///
/// ```
/// use parasdm::model::Zone;
/// use parasdm::render::svg::{network_svg_with_zones, Labels, NetworkFrame};
/// let frame = NetworkFrame {
///     t: 0.0, users: vec![[0.0, 0.0]], uavs: vec![[1.0, 1.0]], base: Some([0.0, 3.0]),
///     next: vec![Some(1), Some(2), None], free_energy: 2.0, capacities: vec![],
/// };
/// let zones = [Zone::Disc { centre: [2.0, 2.0], radius: 0.5 }];
/// let svg = network_svg_with_zones(&[frame], &[0], Labels::UAV, &zones);
/// assert_eq!(svg.matches("class=\"zone\"").count(), 1);
/// ```
pub fn network_svg_with_zones(
    frames: &[NetworkFrame],
    panels: &[usize],
    labels: Labels,
    zones: &[Zone],
) -> String {
    let shown: Vec<usize> = panels
        .iter()
        .copied()
        .filter(|&i| i < frames.len())
        .collect();
    // common bounding box, 5% padding, equal aspect
    let mut lo = [f64::INFINITY; 2];
    let mut hi = [f64::NEG_INFINITY; 2];
    for f in frames {
        for p in f.users.iter().chain(&f.uavs).chain(f.base.as_ref()) {
            for d in 0..2 {
                if p[d].is_finite() {
                    lo[d] = lo[d].min(p[d]);
                    hi[d] = hi[d].max(p[d]);
                }
            }
        }
    }
    for zone in zones {
        let corners: Vec<[f64; 2]> = match zone {
            Zone::Disc { centre, radius } => vec![
                [centre[0] - radius, centre[1] - radius],
                [centre[0] + radius, centre[1] + radius],
            ],
            Zone::Polygon { vertices } => vertices.clone(),
        };
        for p in corners {
            for d in 0..2 {
                lo[d] = lo[d].min(p[d]);
                hi[d] = hi[d].max(p[d]);
            }
        }
    }
    if !(lo[0] <= hi[0] && lo[1] <= hi[1]) {
        lo = [0.0, 0.0];
        hi = [1.0, 1.0];
    }
    let span = (hi[0] - lo[0]).max(hi[1] - lo[1]).max(1e-9) * 1.1;
    let centre = [(lo[0] + hi[0]) / 2.0, (lo[1] + hi[1]) / 2.0];
    let lo = [centre[0] - span / 2.0, centre[1] - span / 2.0];
    let hi = [centre[0] + span / 2.0, centre[1] + span / 2.0];
    let mut body = String::new();
    for (panel, &i) in shown.iter().enumerate() {
        let f = &frames[i];
        let axes = Axes {
            x0: MARGIN + panel as f64 * (PANEL + MARGIN),
            y0: 30.0,
            w: PANEL,
            h: PANEL,
            lo,
            hi,
        };
        axes.draw(&mut body, "x", "y", false);
        for zone in zones {
            draw_zone(&mut body, &axes, zone);
        }
        let _ = write!(
            body,
            r#"<text x="{:.1}" y="20" text-anchor="middle" font-size="13">t = {}, 𝒱 = {}</text>"#,
            axes.x0 + PANEL / 2.0,
            label(f.t),
            label(f.free_energy)
        );
        let n = f.users.len();
        // UAV paths up to this frame
        for j in 0..f.uavs.len() {
            let points: Vec<String> = frames[..=i]
                .iter()
                .filter_map(|g| g.uavs.get(j))
                .map(|p| {
                    let (x, y) = axes.px(*p);
                    format!("{x:.1},{y:.1}")
                })
                .collect();
            let _ = write!(
                body,
                r#"<polyline points="{}" fill="none" stroke="{}" stroke-width="1.5" stroke-dasharray="4 2" opacity="0.8"/>"#,
                points.join(" "),
                colour(j)
            );
        }
        // routes
        let position = |s: usize| -> Option<[f64; 2]> {
            if s < n {
                Some(f.users[s])
            } else if s < n + f.uavs.len() {
                Some(f.uavs[s - n])
            } else if s == n + f.uavs.len() {
                f.base
            } else {
                None
            }
        };
        for (s, next) in f.next.iter().enumerate() {
            let (Some(a), Some(b)) = (position(s), next.and_then(position)) else {
                continue;
            };
            let ((x1, y1), (x2, y2)) = (axes.px(a), axes.px(b));
            let (dx, dy) = (x2 - x1, y2 - y1);
            let len = dx.hypot(dy);
            if len < 1e-6 {
                continue;
            }
            // stop short of the target's marker
            let shrink = (7.0 / len).min(0.5);
            let (x2, y2) = (x2 - shrink * dx, y2 - shrink * dy);
            if s < n {
                let c = first_uav(f, s).map_or(DIRECT, colour);
                let _ = write!(
                    body,
                    r#"<line x1="{x1:.1}" y1="{y1:.1}" x2="{x2:.1}" y2="{y2:.1}" stroke="{c}" stroke-width="0.8" opacity="0.6" marker-end="url(#arrow)"/>"#
                );
            } else {
                let _ = write!(
                    body,
                    r##"<line x1="{x1:.1}" y1="{y1:.1}" x2="{x2:.1}" y2="{y2:.1}" stroke="#555" stroke-width="2" marker-end="url(#arrow-k)"/>"##
                );
            }
        }
        for (s, u) in f.users.iter().enumerate() {
            let (x, y) = axes.px(*u);
            let c = first_uav(f, s).map_or(DIRECT, colour);
            let _ = write!(
                body,
                r#"<polygon class="user" points="{:.1},{:.1} {:.1},{:.1} {:.1},{:.1}" fill="{c}"/>"#,
                x,
                y - 5.0,
                x - 4.5,
                y + 3.5,
                x + 4.5,
                y + 3.5
            );
        }
        for (j, p) in f.uavs.iter().enumerate() {
            let (x, y) = axes.px(*p);
            let tag = match f.capacities.get(j) {
                Some(&[load, cap]) => {
                    if load >= cap - FULL * cap.abs().max(1.0) {
                        let _ = write!(
                            body,
                            r##"<circle class="full" cx="{x:.1}" cy="{y:.1}" r="10" fill="none" stroke="#d00" stroke-width="2"/>"##
                        );
                    }
                    format!("{}: {}/{}", j + 1, label_1(load), label_1(cap))
                }
                _ => format!("{}", j + 1),
            };
            let _ = write!(
                body,
                r##"<circle class="uav" cx="{x:.1}" cy="{y:.1}" r="6" fill="{}" stroke="#000"/><text x="{:.1}" y="{:.1}" font-weight="bold" paint-order="stroke" stroke="#fff" stroke-width="3">{tag}</text>"##,
                colour(j),
                x + 10.0,
                y - 8.0,
            );
        }
        if let Some(base) = f.base {
            let (x, y) = axes.px(base);
            let _ = write!(
                body,
                r##"<rect class="base" x="{:.1}" y="{:.1}" width="12" height="12" fill="#000"/>"##,
                x - 6.0,
                y - 6.0
            );
        }
    }
    // legend
    let ly = 30.0 + PANEL + 52.0;
    let Labels { source, relay } = labels;
    let has_base = frames.iter().any(|f| f.base.is_some());
    let source_note = if has_base {
        format!("{source} (colour: first-hop {relay}; grey: direct to base)")
    } else {
        format!("{source} (colour: its {relay})")
    };
    let base_entry = if has_base {
        r##"<rect x="470" y="-6" width="12" height="12" fill="#000"/><text x="488" y="4">base station</text>"##
    } else {
        ""
    };
    let _ = write!(
        body,
        r##"<g transform="translate({MARGIN:.0},{ly:.0})"><polygon points="0,-5 -4.5,3.5 4.5,3.5" fill="#1f77b4"/><text x="10" y="4">{source_note}</text><circle cx="290" cy="0" r="6" fill="#d62728" stroke="#000"/><text x="300" y="4">{relay} (dashed: its path so far)</text>{base_entry}<line x1="570" y1="0" x2="600" y2="0" stroke="#555" stroke-width="2" marker-end="url(#arrow-k)"/><text x="606" y="4">next hop</text></g>"##
    );
    let mut height = ly + 20.0;
    if frames.iter().any(|f| !f.capacities.is_empty()) {
        let ly = ly + 22.0;
        let _ = write!(
            body,
            r##"<g transform="translate({MARGIN:.0},{ly:.0})"><circle cx="0" cy="0" r="10" fill="none" stroke="#d00" stroke-width="2"/><circle cx="0" cy="0" r="6" fill="#2ca02c" stroke="#000"/><text x="16" y="4">UAV at capacity; label j: load/capacity (expected inflow per step, users and UAVs)</text></g>"##
        );
        height += 22.0;
    }
    let width = MARGIN + shown.len().max(1) as f64 * (PANEL + MARGIN);
    document(width.max(720.0), height, &body)
}

/// `𝒱(t)` above `‖F(t)‖` on a log axis (non-positive or non-finite values skipped).
pub fn lyapunov_svg(t: &[f64], free_energy: &[f64], grad_norm: &[f64]) -> String {
    let finite = |v: &[f64], log: bool| -> Vec<[f64; 2]> {
        t.iter()
            .zip(v)
            .filter(|(x, y)| x.is_finite() && y.is_finite() && (!log || **y > 0.0))
            .map(|(x, y)| [*x, if log { y.log10() } else { *y }])
            .collect()
    };
    let (v, f) = (finite(free_energy, false), finite(grad_norm, true));
    let range = |pts: &[[f64; 2]], d: usize| {
        let lo = pts.iter().map(|p| p[d]).fold(f64::INFINITY, f64::min);
        let hi = pts.iter().map(|p| p[d]).fold(f64::NEG_INFINITY, f64::max);
        if !(lo <= hi) {
            (0.0, 1.0)
        } else if hi - lo < 1e-12 * lo.abs().max(1.0) {
            (lo - 0.5 * lo.abs().max(1.0), hi + 0.5 * hi.abs().max(1.0))
        } else {
            (lo, hi)
        }
    };
    let (t0, t1) = range(&v.iter().chain(&f).copied().collect::<Vec<_>>(), 0);
    let (v0, v1) = range(&v, 1);
    let (f0, f1) = range(&f, 1);
    let pad = |(a, b): (f64, f64)| (a - 0.05 * (b - a), b + 0.05 * (b - a));
    let (v0, v1) = pad((v0, v1));
    let (f0, f1) = (f0.floor(), f1.ceil().max(f0.floor() + 1.0));
    let mut body = String::new();
    let panels = [
        (&v, [v0, v1], "𝒱(t)", false, "#1f77b4", 30.0),
        (&f, [f0, f1], "‖F(t)‖ (log)", true, "#d62728", 290.0),
    ];
    for (pts, [lo, hi], name, log, c, y0) in panels {
        let axes = Axes {
            x0: 80.0,
            y0,
            w: 560.0,
            h: 200.0,
            lo: [t0, lo],
            hi: [t1, hi],
        };
        axes.draw(&mut body, "t", name, log);
        let line: Vec<String> = pts
            .iter()
            .map(|p| {
                let (x, y) = axes.px(*p);
                format!("{x:.1},{y:.1}")
            })
            .collect();
        let _ = write!(
            body,
            r#"<polyline points="{}" fill="none" stroke="{c}" stroke-width="1.5"/><text x="360" y="{:.0}" text-anchor="middle" font-size="13">{}</text>"#,
            line.join(" "),
            y0 - 10.0,
            if log {
                "gradient norm ‖F(t)‖ = ‖∂𝒱/∂y‖"
            } else {
                "Lyapunov function 𝒱(t) (free energy)"
            }
        );
    }
    document(680.0, 540.0, &body)
}
