//! The long run of the model-file fuzzer: `cargo bench --bench fuzz -- [cases] [seed]`
//! (defaults 20,000 and 1). Prints the cases per second, the outcome counts and every
//! finding (a panic or a non-finite number in a result) with its mutated file.

#[path = "../tests/common/fuzz.rs"]
mod fuzz;

fn main() {
    let args: Vec<String> = std::env::args()
        .skip(1)
        .filter(|a| a != "--bench")
        .collect();
    let cases = args.first().and_then(|a| a.parse().ok()).unwrap_or(20_000);
    let seed = args.get(1).and_then(|a| a.parse().ok()).unwrap_or(1);
    let start = std::time::Instant::now();
    let tally = fuzz::fuzz(seed, cases);
    let secs = start.elapsed().as_secs_f64();
    println!(
        "fuzz: {cases} cases (seed {seed}) in {secs:.1} s, {:.0} cases/s: {} rejected, {} failed with a typed error, {} finished, {} findings",
        cases as f64 / secs,
        tally.rejected,
        tally.failed,
        tally.finished,
        tally.findings.len()
    );
    println!(
        "slowest case: {:.2} s\n  {}",
        tally.slowest.0, tally.slowest.1
    );
    for (case, finding) in &tally.findings {
        println!("finding: {finding}\n  in {case}");
    }
}
