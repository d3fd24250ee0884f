//! Running the built `parasdm` binary from a test.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use serde_json::Value;

/// The crate's root (the binary runs there, so `models/…` paths resolve).
pub fn root() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR"))
}

/// Runs `parasdm ARGS…` in the crate's root and waits for it.
pub fn parasdm(args: &[&str]) -> Output {
    parasdm_with_env(args, &[])
}

/// [`parasdm`] with the environment variables `env` set (and no other `PARASDM_…` setting
/// inherited from the caller's environment).
pub fn parasdm_with_env(args: &[&str], env: &[(&str, &str)]) -> Output {
    let mut command = Command::new(env!("CARGO_BIN_EXE_parasdm"));
    command
        .args(args)
        .current_dir(root())
        .env_remove("PARASDM_MAX_FILE_BYTES");
    for (k, v) in env {
        command.env(k, v);
    }
    command.output().expect("the binary runs")
}

/// The exit code (the binary never dies of a signal in these tests).
pub fn code(o: &Output) -> i32 {
    o.status.code().expect("exited normally")
}

/// Standard output as text.
pub fn stdout(o: &Output) -> String {
    String::from_utf8_lossy(&o.stdout).into_owned()
}

/// Standard error as text.
pub fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

/// Standard output of a successful run, parsed as JSON.
pub fn json_of(o: &Output) -> Value {
    assert!(
        o.status.success(),
        "exit {:?}: {}",
        o.status.code(),
        stderr(o)
    );
    serde_json::from_slice(&o.stdout).unwrap_or_else(|e| panic!("stdout is not JSON: {e}"))
}

/// A fresh, empty scratch directory for one test, `test`, of this test binary.
pub fn scratch(test: &str) -> PathBuf {
    let binary = std::env::current_exe()
        .ok()
        .and_then(|p| p.file_stem().map(|s| s.to_string_lossy().into_owned()))
        .unwrap_or_default();
    let dir = Path::new(env!("CARGO_TARGET_TMPDIR"))
        .join(binary)
        .join(test);
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// Writes `doc` as pretty JSON to `dir/name`; returns the path.
pub fn write(dir: &Path, name: &str, doc: &Value) -> String {
    let path = dir.join(name);
    std::fs::write(&path, serde_json::to_string_pretty(doc).unwrap()).unwrap();
    path.to_string_lossy().into_owned()
}

/// The bytes of the bundled model file `models/NAME`.
pub fn bundled(name: &str) -> Vec<u8> {
    std::fs::read(root().join("models").join(name)).unwrap()
}

/// The bundled model file `models/NAME`, parsed as JSON.
pub fn bundled_json(name: &str) -> Value {
    serde_json::from_slice(&bundled(name)).unwrap()
}

/// Asserts that two JSON documents agree: the same shape, the same strings and booleans, and
/// numbers within a relative `tolerance` (the same run of the same numerics, reached by two
/// routes, may differ in the last bits of a parallel sum).
pub fn assert_json_close(a: &Value, b: &Value, tolerance: f64) {
    fn walk(a: &Value, b: &Value, tolerance: f64, path: &str) {
        match (a, b) {
            (Value::Number(x), Value::Number(y)) => {
                let (x, y) = (x.as_f64().unwrap(), y.as_f64().unwrap());
                assert!(
                    (x - y).abs() <= tolerance * x.abs().max(y.abs()),
                    "{path}: {x} vs {y}"
                );
            }
            (Value::Array(x), Value::Array(y)) => {
                assert_eq!(x.len(), y.len(), "{path}: lengths differ");
                for (i, (x, y)) in x.iter().zip(y).enumerate() {
                    walk(x, y, tolerance, &format!("{path}[{i}]"));
                }
            }
            (Value::Object(x), Value::Object(y)) => {
                let keys = |m: &serde_json::Map<String, Value>| {
                    let mut k: Vec<String> = m.keys().cloned().collect();
                    k.sort();
                    k
                };
                assert_eq!(keys(x), keys(y), "{path}: fields differ");
                for (k, v) in x {
                    walk(v, &y[k], tolerance, &format!("{path}.{k}"));
                }
            }
            _ => assert_eq!(a, b, "{path}"),
        }
    }
    walk(a, b, tolerance, "");
}
