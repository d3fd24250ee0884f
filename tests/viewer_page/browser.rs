//! Driving headless Chromium over the DevTools protocol for the viewer's tests and bench.

use std::ffi::OsStr;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use headless_chrome::protocol::cdp::types::Event;
use headless_chrome::protocol::cdp::Log::LogEntryLevel;
use headless_chrome::protocol::cdp::Runtime::ConsoleAPICalledEventTypeOption;
use headless_chrome::{Browser, LaunchOptions, Tab};
use serde_json::Value;

/// The Chromium binary: `PARASDM_CHROMIUM`, else the usual Debian and Chrome paths.
pub fn chromium() -> PathBuf {
    if let Some(path) = std::env::var_os("PARASDM_CHROMIUM") {
        let path = PathBuf::from(path);
        assert!(
            path.is_file(),
            "PARASDM_CHROMIUM is {}, which is not a file: point it at a Chromium or Chrome binary, \
             or unset it and install Chromium with `scripts/install-test-deps.sh`",
            path.display()
        );
        return path;
    }
    let known = [
        "/usr/bin/chromium",
        "/usr/bin/chromium-browser",
        "/usr/bin/google-chrome",
        "/usr/bin/google-chrome-stable",
    ];
    let on_path = std::env::var_os("PATH").into_iter().flat_map(|p| {
        std::env::split_paths(&p)
            .flat_map(|dir| ["chromium", "chromium-browser", "google-chrome"].map(|n| dir.join(n)))
            .collect::<Vec<_>>()
    });
    let found = known
        .iter()
        .map(PathBuf::from)
        .chain(on_path)
        .find(|p| p.is_file());
    match found {
        Some(p) => p,
        None => panic!(
            "headless Chromium is needed by the viewer's browser test and was not found at {known:?}: \
             install it with `scripts/install-test-deps.sh` (Debian: `apt-get install -y chromium`), \
             or set PARASDM_CHROMIUM to a Chromium or Chrome binary"
        ),
    }
}

/// A headless Chromium with a fresh profile and nothing that reaches the network.
pub fn browser(profile: &Path) -> Browser {
    // a fresh profile: nothing left over from an earlier run
    let _ = std::fs::remove_dir_all(profile);
    std::fs::create_dir_all(profile).unwrap();
    let args: Vec<&OsStr> = [
        "--disable-quic",
        "--no-first-run",
        "--disable-background-networking",
        "--disable-component-update",
        "--disable-sync",
    ]
    .iter()
    .map(OsStr::new)
    .collect();
    let options = LaunchOptions::default_builder()
        .path(Some(chromium()))
        .headless(true)
        .sandbox(false)
        .enable_gpu(false)
        .user_data_dir(Some(profile.to_path_buf()))
        .window_size(Some((1366, 768)))
        .idle_browser_timeout(Duration::from_secs(300))
        .args(args)
        .build()
        .expect("launch options");
    Browser::new(options).expect("Chromium starts")
}

/// The console errors and uncaught exceptions of a tab, collected from the protocol's events.
pub fn watch_errors(tab: &Tab) -> Arc<Mutex<Vec<String>>> {
    let errors = Arc::new(Mutex::new(Vec::new()));
    tab.enable_runtime().unwrap();
    tab.enable_log().unwrap();
    let sink = Arc::clone(&errors);
    tab.add_event_listener(Arc::new(move |event: &Event| {
        let message = match event {
            Event::RuntimeConsoleAPICalled(e)
                if e.params.Type == ConsoleAPICalledEventTypeOption::Error =>
            {
                Some(format!(
                    "console.error: {:?}",
                    e.params.args.iter().map(|a| &a.value).collect::<Vec<_>>()
                ))
            }
            Event::RuntimeExceptionThrown(e) => {
                Some(format!("exception: {:?}", e.params.exception_details))
            }
            Event::LogEntryAdded(e) if e.params.entry.level == LogEntryLevel::Error => {
                Some(format!("log: {}", e.params.entry.text))
            }
            _ => None,
        };
        if let Some(m) = message {
            sink.lock().unwrap().push(m);
        }
    }))
    .unwrap();
    errors
}

/// Evaluates `expression` (awaiting a promise) and returns its JSON value.
pub fn eval(tab: &Tab, expression: &str) -> Value {
    let wrapped = format!("(async () => JSON.stringify(await ({expression})))()");
    let result = tab.evaluate(&wrapped, true).expect("the expression runs");
    let text = result
        .value
        .and_then(|v| v.as_str().map(str::to_string))
        .unwrap_or_default();
    serde_json::from_str(&text).unwrap_or(Value::Null)
}

/// Waits for the page's two next animation frames (so the last input has been drawn).
pub fn settle(tab: &Tab) {
    eval(
        tab,
        "new Promise(r => requestAnimationFrame(() => requestAnimationFrame(() => r(true))))",
    );
}

/// Opens `page` and waits until the viewer says it is ready.
pub fn open(tab: &Tab, page: &Path) {
    tab.navigate_to(&format!("file://{}", page.display()))
        .unwrap();
    tab.wait_until_navigated().unwrap();
    let start = Instant::now();
    while eval(
        tab,
        "!!(window.parasdmViewer && window.parasdmViewer.ready)",
    ) != Value::Bool(true)
    {
        assert!(
            start.elapsed() < Duration::from_secs(30),
            "{}: the viewer never became ready",
            page.display()
        );
        std::thread::sleep(Duration::from_millis(50));
    }
    settle(tab);
}
