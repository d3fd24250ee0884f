//! A self-contained HTML page that plays an [`Animation`]: the network on a canvas (sources
//! coloured by their first hop, relays with their trails, the base, every frame's routes,
//! capacities `load/capacity` with full relays ringed in red, exclusion zones and environment
//! discs), the curves of the run beside it with a cursor at the current time, and the controls
//! a person expects (play/pause, a slider with the events marked on it, speed, frame steps,
//! keyboard: space, ←/→, Home/End, hover for a node's name, route and values).
//!
//! The page needs no network: script and styles are inlined and the data is embedded as one
//! JSON document (`<script type="application/json" id="parasdm-data">`) whose large arrays are
//! packed as base64 of little-endian `Float64Array` / `Int32Array` bytes (exact, and about a
//! third of the size of decimal text). Its layout ([`PAGE_FORMAT`]):
//!
//! * `frames.at`, `frames.value`: `f64[F]`; `frames.positions`: `f64[F·N·2]` (frame-major,
//!   node order `x, y`); `frames.next`: `i32[F·N]` (next node, `-1` none, `-2` no routes at
//!   this frame); `frames.capacities`: `f64[F·C·3]` (`load, bound, price` of each node of
//!   `constrained`, or `null`); `frames.node_values`: `f64[F·N]` (or `null`);
//!   `frames.environment`: per frame a list of zones (a disc with an `opacity` in [0, 1] where
//!   the report gives one);
//! * `series[i].x`, `series[i].y`: `f64`; `marks[i].x`: `f64`; the rest plain JSON.
//!
//! The page exposes `window.parasdmViewer` for scripts and tests (`seek`, `play`, `pause`,
//! `state`, `drawn`, `measure`).
//!
//! ```
//! use parasdm::render::{animation::Animation, html};
//! let report = r#"{"stop": {"kind": "horizon"}, "steps": [],
//!   "frames": [{"t": 0, "lyapunov": 1, "facilities": [[1, 1]], "points": [[0, 0]],
//!               "assignment": {"point-1": "facility-1"}}]}"#;
//! let page = html::page(&Animation::from_report_json(report)?);
//! assert!(page.starts_with("<!DOCTYPE html>") && page.contains("id=\"parasdm-data\""));
//! assert!(!page.contains("http://") && !page.contains("https://")); // nothing to fetch
//! # Ok::<(), parasdm::render::animation::ReportError>(())
//! ```

use base64::engine::general_purpose::STANDARD;
use base64::Engine;
use serde_json::{json, Value};

use super::animation::{Animation, Axis, Frame, ReportError};

/// The version of the embedded data layout (`"format"` of the data document).
pub const PAGE_FORMAT: &str = "parasdm-viewer/1";

const SCRIPT: &str = include_str!("viewer.js");
const STYLE: &str = include_str!("viewer.css");

/// base64 of the little-endian bytes of `values`.
fn packed_f64(values: impl Iterator<Item = f64>) -> String {
    let bytes: Vec<u8> = values.flat_map(f64::to_le_bytes).collect();
    STANDARD.encode(bytes)
}

fn packed_i32(values: impl Iterator<Item = i32>) -> String {
    let bytes: Vec<u8> = values.flat_map(i32::to_le_bytes).collect();
    STANDARD.encode(bytes)
}

/// The environment of frame `f` as drawn: each zone with its `opacity` where it has one.
fn environment_of(f: &Frame) -> Vec<Value> {
    f.environment
        .iter()
        .enumerate()
        .map(|(i, zone)| {
            let mut z = json!(zone);
            if let (Some(Some(a)), Some(map)) = (f.environment_opacity.get(i), z.as_object_mut()) {
                map.insert("opacity".into(), json!(a));
            }
            z
        })
        .collect()
}

/// The data document embedded in the page (see the module docs for its layout).
pub fn page_data(animation: &Animation) -> Value {
    let frames = &animation.frames;
    let n = animation.nodes.len();
    let next = frames.iter().flat_map(|f| match &f.next {
        Some(next) => next
            .iter()
            .map(|s| s.map_or(-1, |s| i32::try_from(s).unwrap_or(-1)))
            .collect::<Vec<_>>(),
        None => vec![-2; n],
    });
    let capacities = (!animation.constrained.is_empty()).then(|| {
        let c = animation.constrained.len();
        packed_f64(frames.iter().flat_map(|f| {
            (0..c).flat_map(move |j| {
                f.capacities
                    .get(j)
                    .map_or([f64::NAN; 3], |x| [x.load, x.bound, x.price])
            })
        }))
    });
    let node_values = frames.iter().any(|f| !f.node_values.is_empty()).then(|| {
        packed_f64(
            frames
                .iter()
                .flat_map(|f| (0..n).map(|i| f.node_values.get(i).copied().unwrap_or(f64::NAN))),
        )
    });
    json!({
        "format": PAGE_FORMAT,
        "title": animation.title,
        "axis": match animation.axis { Axis::Time => "time", Axis::LogBeta => "log_beta" },
        "labels": animation.labels,
        "nodes": animation.nodes,
        "constrained": animation.constrained,
        "zones": animation.zones,
        "notes": animation.notes,
        "events": animation.events,
        "frames": {
            "count": frames.len(),
            "at": packed_f64(frames.iter().map(|f| f.at)),
            "value": packed_f64(frames.iter().map(|f| f.value)),
            "positions": packed_f64(frames.iter().flat_map(|f| f.positions.iter().flatten().copied())),
            "next": packed_i32(next),
            "capacities": capacities,
            "node_values": node_values,
            "environment": frames.iter().map(environment_of).collect::<Vec<_>>(),
        },
        "series": animation.series.iter().map(|s| json!({
            "name": s.name,
            "log": s.log,
            "x": packed_f64(s.x.iter().copied()),
            "y": packed_f64(s.y.iter().copied()),
        })).collect::<Vec<_>>(),
        "marks": animation.marks.iter().map(|m| json!({
            "name": m.name,
            "of": m.of,
            "x": packed_f64(m.x.iter().copied()),
        })).collect::<Vec<_>>(),
    })
}

/// `text` safe inside an HTML element: `<`, `>` and `&` (which JSON only has inside strings)
/// as JSON escapes.
fn script_safe(text: &str) -> String {
    text.replace('<', "\\u003c")
        .replace('>', "\\u003e")
        .replace('&', "\\u0026")
}

fn escape_html(text: &str) -> String {
    text.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
        .replace('"', "&quot;")
}

/// The page playing `animation` (see the module docs).
pub fn page(animation: &Animation) -> String {
    let data = script_safe(&page_data(animation).to_string());
    let title = escape_html(&animation.title);
    format!(
        r#"<!DOCTYPE html>
<html lang="en">
<head>
<meta charset="utf-8">
<meta name="viewport" content="width=device-width, initial-scale=1">
<title>{title} · parasdm</title>
<style>
{STYLE}</style>
</head>
<body>
<header><h1 id="title">{title}</h1><div id="notes"></div></header>
<main>
<section id="network-panel"><canvas id="network" aria-label="network"></canvas><div id="legend"></div><div id="tooltip" hidden></div></section>
<section id="plots-panel"><canvas id="plots" aria-label="curves"></canvas></section>
</main>
<footer id="controls">
<button id="play" title="play / pause (space)" aria-label="play"><svg viewBox="0 0 16 16"><path id="play-icon" d="M4 2.5v11l9-5.5z"/></svg></button>
<button id="prev" title="previous frame (←)" aria-label="previous frame"><svg viewBox="0 0 16 16"><path d="M3 3h2v10H3zM14 3v10L6 8z"/></svg></button>
<button id="next" title="next frame (→)" aria-label="next frame"><svg viewBox="0 0 16 16"><path d="M11 3h2v10h-2zM2 3v10l8-5z"/></svg></button>
<div id="track"><input id="slider" type="range" min="0" max="1" step="any" value="0" aria-label="time"><div id="ticks"></div></div>
<span id="clock"></span>
<label>speed <select id="speed"><option value="0.25">¼×</option><option value="0.5">½×</option><option value="1" selected>1×</option><option value="2">2×</option><option value="4">4×</option><option value="8">8×</option></select></label>
</footer>
<script type="application/json" id="parasdm-data">{data}</script>
<script>
{SCRIPT}</script>
</body>
</html>
"#
    )
}

/// The page of a report's JSON text (of `parasdm simulate` or `parasdm solve`): [`page`] of
/// [`Animation::from_report_json`].
pub fn report_page(text: &str) -> Result<String, ReportError> {
    Ok(page(&Animation::from_report_json(text)?))
}
