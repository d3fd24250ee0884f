//! A short deterministic run of the model-file fuzzer (`tests/common/fuzz.rs`): a few
//! thousand mutations of the bundled models through load → validate → solve → simulate. Every
//! case must end in a typed error or a finite result; the long run is
//! `cargo bench --bench fuzz -- <cases> <seed>`.

#[path = "common/fuzz.rs"]
mod fuzz;

#[test]
fn mutated_model_files_get_a_typed_error_or_a_finite_result() {
    let tally = fuzz::fuzz(2026, 2000);
    let report: Vec<String> = tally
        .findings
        .iter()
        .take(5)
        .map(|(case, finding)| format!("{finding}\n  in {}", &case[..case.len().min(600)]))
        .collect();
    assert!(
        tally.findings.is_empty(),
        "{} findings, the first:\n{}",
        tally.findings.len(),
        report.join("\n")
    );
    // the mutations reach every stage: some files are refused, some solved
    assert!(tally.rejected > 0 && tally.finished > 0, "{tally:?}");
}

#[test]
fn the_fuzzer_finds_a_non_finite_result_when_there_is_one() {
    // the checks of a case are not vacuous: a NaN in a result is a finding
    assert!(fuzz::finite("values", &[1.0, f64::NAN]).is_err());
    assert!(fuzz::finite("values", &[1.0, 2.0]).is_ok());
}
