//! Shared by the viewer tests and bench: running the CLI on bundled models and reading the data a page
//! embeds, decoded here from its documented layout (not by the crate's own code).
#![allow(dead_code)]

pub mod browser;

use std::path::{Path, PathBuf};
use std::process::Command;

use base64::engine::general_purpose::STANDARD;
use base64::Engine;
use serde_json::{json, Value};

/// A fresh directory for this test binary's files.
pub fn scratch(test: &str) -> PathBuf {
    let dir = Path::new(env!("CARGO_TARGET_TMPDIR"))
        .join(format!("viewer-{test}-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

pub fn model(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("models")
        .join(name)
}

/// The bundled files `parasdm simulate` runs on moving models: `uav_network`, `clustering`
/// with dynamics, and `tabular` with prescribed blocks.
pub fn dynamic_models() -> Vec<PathBuf> {
    bundled(|doc| {
        doc["kind"] == "uav_network"
            || (doc["kind"] == "clustering" && !doc["dynamics"].is_null())
            || (doc["kind"] == "tabular"
                && serde_json::to_string(doc)
                    .unwrap()
                    .contains("\"prescribed\""))
    })
}

/// The positions a simulation frame of the model file `file` records for the page's nodes, in
/// the page's order: users, UAVs and the base; points and facilities; or, for a tabular run,
/// the states whose block is `[x, y]`, in the file's order. The second list: those of the
/// relays (UAVs, facilities, manipulable states).
pub fn recorded_positions(
    file: &Path,
    report: &Value,
    frame: &Value,
) -> (Vec<[f64; 2]>, Vec<[f64; 2]>) {
    let list = |key: &str| -> Vec<[f64; 2]> {
        frame[key]
            .as_array()
            .map_or_else(Vec::new, |l| l.iter().map(xy).collect())
    };
    if frame.get("uavs").is_some() {
        let mut all = list("users");
        all.extend(list("uavs"));
        all.push(xy(&frame["base"]));
        return (all, list("uavs"));
    }
    if frame.get("facilities").is_some() {
        let mut all = list("points");
        all.extend(list("facilities"));
        return (all, list("facilities"));
    }
    let doc: Value = serde_json::from_str(&std::fs::read_to_string(file).unwrap()).unwrap();
    let (mut all, mut relays) = (Vec::new(), Vec::new());
    for state in doc["states"].as_array().unwrap() {
        let name = state["name"].as_str().unwrap();
        assert!(frame["value"].get(name).is_some(), "V*({name}) recorded");
        let block = frame["parameters"][name].as_array().unwrap();
        if block.len() != 2 {
            continue;
        }
        all.push(xy(&frame["parameters"][name]));
        if report["roles"][name] == "manipulable" {
            relays.push(xy(&frame["parameters"][name]));
        }
    }
    (all, relays)
}

/// The bundled files `parasdm solve` anneals: static ones with manipulable parameters.
pub fn annealed_models() -> Vec<PathBuf> {
    bundled(|doc| {
        doc["dynamics"].is_null()
            && (matches!(doc["kind"].as_str(), Some("clustering" | "small_cells"))
                || serde_json::to_string(doc)
                    .unwrap()
                    .contains("\"manipulable\""))
    })
}

fn bundled(keep: impl Fn(&Value) -> bool) -> Vec<PathBuf> {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("models");
    let mut files: Vec<PathBuf> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|x| x == "json"))
        .filter(|p| keep(&serde_json::from_str(&std::fs::read_to_string(p).unwrap()).unwrap()))
        .collect();
    files.sort();
    files
}

/// Runs `parasdm <command> FILE --out DIR/STEM.json --html DIR/STEM.html --quiet` and returns
/// the report and the page's path.
pub fn run(command: &str, file: &Path, dir: &Path, extra: &[&str]) -> (Value, PathBuf) {
    let stem = file.file_stem().unwrap().to_string_lossy().into_owned();
    let json = dir.join(format!("{stem}.json"));
    let html = dir.join(format!("{stem}.html"));
    let out = Command::new(env!("CARGO_BIN_EXE_parasdm"))
        .arg(command)
        .arg(file)
        .arg("--out")
        .arg(&json)
        .arg("--html")
        .arg(&html)
        .arg("--quiet")
        .args(extra)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "parasdm {command} {}: {}",
        file.display(),
        String::from_utf8_lossy(&out.stderr)
    );
    let report = serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    (report, html)
}

/// The data document embedded in a page.
pub fn embedded(page: &str) -> Value {
    let open = r#"<script type="application/json" id="parasdm-data">"#;
    let start = page.find(open).expect("the page embeds its data") + open.len();
    let end = start + page[start..].find("</script>").unwrap();
    serde_json::from_str(&page[start..end]).unwrap()
}

fn raw(v: &Value) -> Vec<u8> {
    STANDARD
        .decode(v.as_str().expect("a base64 string"))
        .unwrap()
}

pub fn f64s(v: &Value) -> Vec<f64> {
    raw(v)
        .chunks_exact(8)
        .map(|c| f64::from_le_bytes(c.try_into().unwrap()))
        .collect()
}

pub fn i32s(v: &Value) -> Vec<i32> {
    raw(v)
        .chunks_exact(4)
        .map(|c| i32::from_le_bytes(c.try_into().unwrap()))
        .collect()
}

/// `[x, y]` of a JSON pair.
pub fn xy(v: &Value) -> [f64; 2] {
    [v[0].as_f64().unwrap(), v[1].as_f64().unwrap()]
}

/// A two-frame UAV report with every optional layer: zones, a rain cell per frame, tracking
/// records and regularised steps.
pub fn report_with_layers() -> Value {
    let frame = |t: f64, rain: f64| {
        json!({"t": t, "lyapunov": 3.0 - t, "uavs": [[1.0 + t, 1.0], [3.0, 1.0 + t]],
               "users": [[0, 0], [4, 0], [2, 3]], "base": [2, -2],
               "routes": {"user-1": "uav-1", "user-2": "uav-2", "user-3": "base",
                          "uav-1": "base", "uav-2": "uav-1"},
               "environment": [{"name": "rain", "centre": [rain, 2.0], "radius": 0.8, "attenuation": 0.5}]})
    };
    let step = |t: f64, regularised: bool| {
        json!({"t": t, "lyapunov": 3.0 - t, "grad_norm": 1e-3 / (1.0 + t), "control_norm": 0.5,
               "saturated": false, "hessian_regularised": regularised,
               "tracking_error": {"grad_norm": 1e-3, "to_optimum": 1e-4 * t}})
    };
    json!({"model": "layers", "stop": {"kind": "horizon"}, "guarantee_voided": false,
           "zones": [{"disc": {"centre": [2.0, 1.0], "radius": 0.3}, "name": "no-fly"},
                     {"polygon": {"vertices": [[0, 2], [1, 2], [0.5, 3]]}}],
           "steps": [step(0.5, true), step(1.0, false)],
           "frames": [frame(0.0, 0.0), frame(1.0, 1.5)]})
}
