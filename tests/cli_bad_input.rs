//! Hostile inputs to the `parasdm` binary: files that are too large, endless, not UTF-8 or
//! start with a byte-order mark, and negative numbers given to numeric flags. Each must get
//! a clear message and the documented exit code, never a crash or a runaway read.

mod common;

use common::cli::{bundled, parasdm, parasdm_with_env, scratch, stderr};

#[test]
fn an_endless_input_stops_at_the_file_size_cap() {
    // /dev/zero never ends: without a cap the loader reads until memory runs out
    let o = parasdm_with_env(
        &["validate", "/dev/zero"],
        &[("PARASDM_MAX_FILE_BYTES", "100000")],
    );
    let err = stderr(&o);
    assert_eq!(o.status.code(), Some(1), "{err}");
    assert!(
        err.contains("larger than the limit of 100000 bytes")
            && err.contains("PARASDM_MAX_FILE_BYTES"),
        "{err}"
    );
}

#[test]
fn the_file_size_cap_can_be_raised_and_lowered() {
    let dir = scratch("cap");
    let file = dir.join("relay-chain.json");
    let text = bundled("relay-chain.json");
    std::fs::write(&file, &text).unwrap();
    let path = file.to_str().unwrap();
    let len = text.len().to_string();
    let shorter = (text.len() - 1).to_string();
    // exactly the file's size is allowed, one byte less is not
    assert_eq!(
        parasdm_with_env(&["validate", path], &[("PARASDM_MAX_FILE_BYTES", &len)])
            .status
            .code(),
        Some(0)
    );
    let o = parasdm_with_env(&["validate", path], &[("PARASDM_MAX_FILE_BYTES", &shorter)]);
    assert_eq!(o.status.code(), Some(1), "{}", stderr(&o));
    let o = parasdm_with_env(&["validate", path], &[("PARASDM_MAX_FILE_BYTES", "lots")]);
    assert_eq!(o.status.code(), Some(1));
    assert!(stderr(&o).contains("not a byte count"), "{}", stderr(&o));
}

#[test]
fn text_that_is_not_utf8_names_the_offset_of_the_bad_byte() {
    let dir = scratch("utf8");
    let file = dir.join("latin1.json");
    let mut text = bundled("relay-chain.json");
    // a Latin-1 'é' in the middle of the file
    let at = text.len() / 2;
    text.insert(at, 0xe9);
    std::fs::write(&file, &text).unwrap();
    let o = parasdm(&["validate", file.to_str().unwrap()]);
    let err = stderr(&o);
    assert_eq!(
        o.status.code(),
        Some(1),
        "exit 1 (invalid file), not 4 (I/O): {err}"
    );
    assert!(
        err.contains("not UTF-8") && err.contains(&format!("byte offset {at}")),
        "{err}"
    );
}

#[test]
fn a_byte_order_mark_is_skipped() {
    let dir = scratch("bom");
    let file = dir.join("bom.json");
    let mut text = vec![0xef, 0xbb, 0xbf];
    text.extend(bundled("relay-chain.json"));
    std::fs::write(&file, &text).unwrap();
    let with_bom = parasdm(&["solve", file.to_str().unwrap(), "--beta", "2"]);
    assert_eq!(with_bom.status.code(), Some(0), "{}", stderr(&with_bom));
    let plain = parasdm(&["solve", "models/relay-chain.json", "--beta", "2"]);
    assert_eq!(with_bom.stdout, plain.stdout);
}

#[test]
fn negative_numbers_reach_the_validation_of_their_flag() {
    // clap would take `-1` for a flag and print a usage error about `-1`
    let o = parasdm(&["solve", "models/relay-chain.json", "--beta", "-1"]);
    let err = stderr(&o);
    assert_ne!(o.status.code(), Some(0));
    assert!(!err.contains("unexpected argument"), "{err}");
    assert!(err.contains("β = -1"), "{err}");
    let o = parasdm(&["simulate", "models/uav-network.json", "--horizon", "-2"]);
    let err = stderr(&o);
    assert_ne!(o.status.code(), Some(0));
    assert!(
        !err.contains("unexpected argument") && err.contains("horizon"),
        "{err}"
    );
}
