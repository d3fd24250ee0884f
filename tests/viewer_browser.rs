//! The HTML viewer in a real browser (headless Chromium over the DevTools protocol), used as a
//! person would: load the page, no console error, drag the slider to the last frame and read
//! back the UAV positions drawn, step with the keyboard, play, hover a UAV, screenshot.
//!
//! Chromium is required: the test fails (it does not skip) without it. Install it with
//! `scripts/install-test-deps.sh` (Debian's `chromium` package), or point `PARASDM_CHROMIUM`
//! at a Chromium or Chrome binary.

mod viewer_page;

use std::path::Path;
use std::time::Duration;

use headless_chrome::browser::tab::point::Point;
use headless_chrome::protocol::cdp::Page::CaptureScreenshotFormatOption;
use headless_chrome::Tab;
use serde_json::json;
use serde_json::Value;
use viewer_page::browser::{browser, eval, open, settle, watch_errors};
use viewer_page::{
    dynamic_models, model, recorded_positions, report_with_layers, run, scratch, xy,
};

/// Decodes a PNG screenshot and counts its pixels that are not the background, and its colours.
fn picture_stats(png: &[u8]) -> (usize, usize, usize) {
    let decoder = png::Decoder::new(std::io::Cursor::new(png));
    let mut reader = decoder.read_info().unwrap();
    let mut buf = vec![0; reader.output_buffer_size().unwrap()];
    let info = reader.next_frame(&mut buf).unwrap();
    let channels = info.color_type.samples();
    let pixels = &buf[..info.buffer_size()];
    let first = &pixels[..channels];
    let mut colours = std::collections::HashSet::new();
    let mut differing = 0;
    for px in pixels.chunks_exact(channels) {
        if px != first {
            differing += 1;
        }
        if colours.len() < 4096 {
            colours.insert(px.to_vec());
        }
    }
    (pixels.len() / channels, differing, colours.len())
}

fn screenshot(tab: &Tab, path: &Path) {
    let png = tab
        .capture_screenshot(CaptureScreenshotFormatOption::Png, None, None, true)
        .unwrap();
    std::fs::write(path, &png).unwrap();
    let (pixels, differing, colours) = picture_stats(&png);
    assert!(pixels >= 1000 * 500, "{}: {pixels} pixels", path.display());
    assert!(
        differing > pixels / 20,
        "{}: the screenshot is blank ({differing} of {pixels} pixels differ)",
        path.display()
    );
    assert!(colours > 50, "{}: {colours} colours", path.display());
}

/// `[x, y]` of relay `j` as the page drew it.
fn drawn_relays(tab: &Tab) -> Vec<[f64; 2]> {
    eval(tab, "window.parasdmViewer.drawn()")["relays"]
        .as_array()
        .unwrap()
        .iter()
        .map(xy)
        .collect()
}

fn assert_close(shown: &[[f64; 2]], recorded: &[Value], what: &str) {
    assert_eq!(shown.len(), recorded.len(), "{what}");
    for (j, (s, r)) in shown.iter().zip(recorded).enumerate() {
        let r = xy(r);
        for c in 0..2 {
            assert!(
                (s[c] - r[c]).abs() <= 1e-9,
                "{what}: relay {j} drawn at {s:?}, recorded at {r:?}"
            );
        }
    }
}

/// The UAV-capacity run, as a person uses the page: slider, keys, play, hover.
fn uav_capacity_in_use(tab: &Tab, dir: &Path) {
    let (report, page) = run("simulate", &model("uav-capacity.json"), dir, &[]);
    open(tab, &page);
    let frames = report["frames"].as_array().unwrap();
    let last = frames.len() - 1;
    // drag the slider to its end: the last frame's UAVs, as recorded
    eval(
        tab,
        "(() => { const s = document.getElementById('slider'); s.value = s.max; \
               s.dispatchEvent(new Event('input', {bubbles: true})); return true; })()",
    );
    settle(tab);
    let drawn = eval(tab, "window.parasdmViewer.drawn()");
    assert_eq!(drawn["frame"], last);
    assert_close(
        &drawn_relays(tab),
        frames[last]["uavs"].as_array().unwrap(),
        "last frame",
    );
    let full = frames[last]["constraints"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|c| {
            c["load"].as_f64().unwrap() >= c["bound"].as_f64().unwrap() * (1.0 - 1e-3) - 1e-9
        })
        .count();
    assert_eq!(drawn["counts"]["full"], full, "full UAVs ringed");
    assert!(
        drawn["counts"]["routes"].as_u64().unwrap() >= 40,
        "every user's route drawn"
    );
    // ← steps back one frame: that frame's UAVs
    tab.press_key("ArrowLeft").unwrap();
    settle(tab);
    assert_close(
        &drawn_relays(tab),
        frames[last - 1]["uavs"].as_array().unwrap(),
        "← one frame back",
    );
    tab.press_key("Home").unwrap();
    settle(tab);
    assert_close(
        &drawn_relays(tab),
        frames[0]["uavs"].as_array().unwrap(),
        "Home",
    );
    // play (space) advances time; space again pauses
    let before = eval(tab, "window.parasdmViewer.state()")["at"]
        .as_f64()
        .unwrap();
    tab.press_key(" ").unwrap();
    std::thread::sleep(Duration::from_millis(700));
    let playing = eval(tab, "window.parasdmViewer.state()");
    assert_eq!(playing["playing"], true);
    assert!(
        playing["at"].as_f64().unwrap() > before,
        "play advances time: {playing}"
    );
    tab.press_key(" ").unwrap();
    settle(tab);
    let paused = eval(tab, "window.parasdmViewer.state()");
    assert_eq!(paused["playing"], false);
    assert!(
        eval(tab, "window.parasdmViewer.drawn()")["at"]
            .as_f64()
            .unwrap()
            > before
    );
    // the play button works too
    tab.find_element("#play").unwrap().click().unwrap();
    std::thread::sleep(Duration::from_millis(300));
    assert_eq!(eval(tab, "window.parasdmViewer.state()")["playing"], true);
    tab.find_element("#play").unwrap().click().unwrap();
    // hover UAV 1: its name, route and load
    eval(
        tab,
        "window.parasdmViewer.seek(window.parasdmViewer.range[1])",
    );
    settle(tab);
    let at = eval(tab, "window.parasdmViewer.screen('uav-1')");
    tab.move_mouse_to_point(Point {
        x: at[0].as_f64().unwrap(),
        y: at[1].as_f64().unwrap(),
    })
    .unwrap();
    settle(tab);
    let tip = eval(tab, "document.getElementById('tooltip').hidden ? '' : document.getElementById('tooltip').textContent");
    let tip = tip.as_str().unwrap_or_default();
    assert!(tip.starts_with("uav-1 (UAV)"), "tooltip: {tip:?}");
    assert!(tip.contains("route: uav-1 → "), "tooltip: {tip:?}");
    assert!(tip.contains("capacity 12"), "tooltip: {tip:?}");
    screenshot(tab, &dir.join("uav-capacity.png"));
}

#[test]
fn the_viewer_plays_in_a_browser() {
    let dir = scratch("browser");
    let browser = browser(&dir.join("profile"));
    let tab = browser.new_tab().unwrap();
    let errors = watch_errors(&tab);
    uav_capacity_in_use(&tab, &dir);
    // every bundled dynamic model: loads, draws its last frame as recorded, screenshot
    for file in dynamic_models() {
        let (report, page) = run("simulate", &file, &dir, &[]);
        open(&tab, &page);
        eval(
            &tab,
            "window.parasdmViewer.seek(window.parasdmViewer.range[1])",
        );
        settle(&tab);
        let frames = report["frames"].as_array().unwrap();
        let last = frames.last().unwrap();
        let (all, relays) = recorded_positions(&file, &report, last);
        let recorded: Vec<Value> = relays.iter().map(|p| json!(p)).collect();
        assert!(!recorded.is_empty(), "{}", file.display());
        assert_close(&drawn_relays(&tab), &recorded, &file.display().to_string());
        // every node, and the environment discs (the rain cell) where the frame records them
        let drawn = eval(&tab, "window.parasdmViewer.drawn()");
        let positions: Vec<[f64; 2]> = drawn["positions"]
            .as_array()
            .unwrap()
            .chunks(2)
            .map(|p| [p[0].as_f64().unwrap(), p[1].as_f64().unwrap()])
            .collect();
        let all: Vec<Value> = all.iter().map(|p| json!(p)).collect();
        assert_close(&positions, &all, &format!("{}: every node", file.display()));
        let env = last["environment"]
            .as_array()
            .map_or(&[][..], |l| l.as_slice());
        let shown = drawn["environment"].as_array().unwrap();
        assert_eq!(shown.len(), env.len(), "{}", file.display());
        assert_eq!(drawn["counts"]["environment"], env.len());
        for (d, r) in shown.iter().zip(env) {
            assert_eq!(d["name"], r["name"]);
            assert_close(&[xy(&d["centre"])], &[r["centre"].clone()], "disc centre");
            assert!((d["radius"].as_f64().unwrap() - r["radius"].as_f64().unwrap()).abs() <= 1e-9);
            assert_eq!(d["opacity"], r["attenuation"]);
        }
        let stem = file.file_stem().unwrap().to_string_lossy().into_owned();
        screenshot(&tab, &dir.join(format!("{stem}.png")));
    }
    // an annealing path: the last step shows the final parameters
    let (report, page) = run("solve", &model("clustering-gaussian.json"), &dir, &[]);
    open(&tab, &page);
    tab.press_key("End").unwrap();
    settle(&tab);
    let facilities: Vec<Value> = report["gradient"]
        .as_object()
        .unwrap()
        .keys()
        .map(|k| report["parameters"][k].clone())
        .collect();
    assert_close(&drawn_relays(&tab), &facilities, "final β");
    screenshot(&tab, &dir.join("clustering-gaussian.png"));
    // a report with every optional layer (zones, a rain cell, tracking records)
    let page = dir.join("layers.html");
    let text = report_with_layers().to_string();
    std::fs::write(&page, parasdm::render::html::report_page(&text).unwrap()).unwrap();
    open(&tab, &page);
    let counts = &eval(&tab, "window.parasdmViewer.drawn()")["counts"];
    assert_eq!(counts["zones"], 2, "{counts}");
    assert_eq!(counts["environment"], 1, "{counts}");
    assert_eq!(counts["marks"], 1, "{counts}");
    screenshot(&tab, &dir.join("layers.png"));
    let errors = errors.lock().unwrap();
    assert!(errors.is_empty(), "console errors: {errors:#?}");
    eprintln!("screenshots in {}", dir.display());
}
