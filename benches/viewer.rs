//! Benchmark of the HTML viewer in headless Chromium: the frame rate a large run plays at.
//!
//! ```text
//! cargo bench --bench viewer              # 1,000 users × 20 UAVs × 400 frames
//! cargo bench --bench viewer -- --quick   # 200 users × 10 UAVs × 100 frames
//! ```
//!
//! The run is a real closed-loop simulation (`uav_network`, seeded random walks, UAVs spread
//! over the users, speed limit 2, RK4 with Δt = 0.01, a frame every 0.01). The page plays it
//! at 1× for 5 s in a 1366 × 768 window; the page itself times every drawn frame
//! (`parasdmViewer.measure`: `requestAnimationFrame` stamps and the time spent drawing). The
//! bundled 40-user run is measured the same way in the same browser as the baseline. Needs
//! Chromium (`scripts/install-test-deps.sh`).

#[path = "../tests/viewer_page/mod.rs"]
mod viewer_page;

use std::time::Instant;

use parasdm::format::{self, ModelFile};
use parasdm::render::{animation::Animation, html};
use serde_json::{json, Value};
use viewer_page::browser::{browser, eval, open};
use viewer_page::{model, run, scratch};

/// The simulated run's report: `users × uavs`, `frames` frames 0.01 apart.
fn large_report(users: usize, uavs: usize, frames: usize) -> Value {
    let doc = json!({
        "format": "parasdm/1", "kind": "uav_network", "name": format!("{users} users × {uavs} UAVs"),
        "generate": {"users": users, "uavs": uavs, "seed": 7, "side": 10.0, "motion": {"random": {"speed": 0.5}}},
        "placement": "spread",
        "solver": {"beta": 10.0, "law": "lyapunov", "k0": 1.0, "integrator": "rk4", "time_step": 0.01,
                   "horizon": frames as f64 * 0.01, "output_interval": 0.01, "speed_limit": 2.0}
    });
    let ModelFile::UavNetwork(file) = format::parse(&doc.to_string()).expect("a valid file") else {
        unreachable!("the document is a uav_network")
    };
    let net = file.compile().expect("the scenario compiles");
    let settings = format::simulation_settings_from(file.solver.as_ref());
    let start = Instant::now();
    let sim = parasdm::dynamics::Simulator::new(&net)
        .settings(settings)
        .run()
        .expect("the run completes");
    let mut report = format::simulation_report(&net, &sim);
    report.model = file.name.clone();
    println!(
        "simulated {} frames, {} steps in {:.1} s",
        report.frames.len(),
        report.steps.len(),
        start.elapsed().as_secs_f64()
    );
    serde_json::to_value(&report).expect("the report serialises")
}

fn load() -> String {
    std::fs::read_to_string("/proc/loadavg")
        .map(|s| s.split_whitespace().take(3).collect::<Vec<_>>().join(" "))
        .unwrap_or_else(|_| "unknown".into())
}

fn main() {
    let quick = std::env::args().any(|a| a == "--quick");
    let (users, uavs, frames) = if quick {
        (200, 10, 100)
    } else {
        (1000, 20, 400)
    };
    let dir = scratch("bench");
    let report = large_report(users, uavs, frames);
    let start = Instant::now();
    let text = report.to_string();
    let animation = Animation::from_report_json(&text).expect("the report reads");
    let page = html::page(&animation);
    println!(
        "page: {:.1} MB, made in {:.2} s (report read and packed)",
        page.len() as f64 / 1e6,
        start.elapsed().as_secs_f64()
    );
    let large = dir.join("large.html");
    std::fs::write(&large, &page).expect("the page is written");
    let (_, baseline) = run("simulate", &model("uav-network.json"), &dir, &[]);

    let browser = browser(&dir.join("profile"));
    let tab = browser.new_tab().expect("a tab");
    println!("\nload average before: {}", load());
    println!("| run | nodes × frames | ready after | fps (5 s at 1×) | draw mean | draw p95 | draw max |");
    println!("|---|---|---|---|---|---|---|");
    let mut draws = Vec::new();
    for (name, path, size) in [
        ("uav-network (baseline)", &baseline, "45 × 41".to_string()),
        (
            "large",
            &large,
            format!("{} × {}", users + uavs + 1, frames + 1),
        ),
    ] {
        let start = Instant::now();
        open(&tab, path);
        let ready = start.elapsed().as_secs_f64();
        let m = eval(&tab, "window.parasdmViewer.measure(5000)");
        let ms = |k: &str| m[k].as_f64().unwrap_or(f64::NAN);
        draws.push(ms("draw_mean_ms"));
        println!(
            "| {name} | {size} | {ready:.2} s | {:.1} | {:.2} ms | {:.2} ms | {:.2} ms |",
            ms("fps"),
            ms("draw_mean_ms"),
            ms("draw_p95_ms"),
            ms("draw_max_ms")
        );
    }
    println!(
        "\ndraw time, large / baseline: {:.1}×; load average after: {}",
        draws[1] / draws[0],
        load()
    );
}
