//! `parasdm simulate`: the closed loop of a `uav_network` file (see docs/cli.md).

use std::path::{Path, PathBuf};

use parasdm::capacity::PolicyRoute;
use parasdm::format::{self, ModelFile};
use parasdm::simulate::simulate_constrained;

use super::{report_format_error, Failure};

/// Flags of `parasdm simulate`.
pub struct SimulateArgs {
    pub file: PathBuf,
    pub out: Option<PathBuf>,
    pub csv: Option<PathBuf>,
    pub svg: Option<PathBuf>,
    pub horizon: Option<f64>,
    pub route: Option<PolicyRoute>,
    pub quiet: bool,
}

fn write(path: &Path, text: &str) -> Result<(), Failure> {
    std::fs::write(path, text).map_err(|e| {
        eprintln!("error: cannot write {}: {e}", path.display());
        Failure(4)
    })
}

/// `out.svg` → `out-lyapunov.svg`.
fn companion(path: &Path) -> PathBuf {
    let stem = path
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_else(|| "simulation".into());
    path.with_file_name(format!("{stem}-lyapunov.svg"))
}

pub fn run(args: SimulateArgs) -> Result<(), Failure> {
    let file = &args.file;
    let parsed = format::load(file).map_err(|e| report_format_error(file, &e))?;
    let ModelFile::UavNetwork(spec) = &parsed else {
        eprintln!(
            "error: `parasdm simulate` needs a file of kind `uav_network`; {} is `{}`",
            file.display(),
            parsed.kind()
        );
        return Err(Failure(1));
    };
    let model = spec.compile().map_err(|e| report_format_error(file, &e))?;
    let mut settings = format::simulation_settings_from(spec.solver.as_ref());
    if let Some(route) = args.route {
        settings.policy.route = route;
    }
    if let Some(h) = args.horizon {
        let interval_given = spec
            .solver
            .as_ref()
            .and_then(|s| s.output_interval)
            .is_some();
        settings.horizon = h;
        if !interval_given {
            settings.output_interval = h / 20.0;
        }
        settings.output_interval = settings.output_interval.min(h);
    }
    if !args.quiet {
        eprintln!(
            "simulating {} to t = {} (β = {}, K0 = {}) ...",
            file.display(),
            settings.horizon,
            settings.soft.beta,
            settings.k0
        );
    }
    if !args.quiet && !model.constraints().is_empty() {
        eprintln!(
            "with {} capacity constraints ({:?} route)",
            model.constraints().len(),
            settings.policy.route
        );
    }
    let sim = simulate_constrained(&model, &settings, model.constraints()).map_err(|e| {
        let code = match e {
            parasdm::Error::InvalidSetting { .. } => 2,
            _ => 3,
        };
        eprintln!("error: simulating {} failed: {e}", file.display());
        Failure(code)
    })?;
    let mut report = format::simulation_report(&model, &sim);
    report.model = parsed.name().map(str::to_string);
    if let format::StopRow::BlowUp { t, reason, .. } = &report.stop {
        eprintln!("warning: the run stopped at t = {t} before the horizon: {reason}");
    }
    if let Some(excess) = report.max_constraint_excess.filter(|&e| e > 1e-6) {
        eprintln!("warning: a capacity was exceeded by up to {excess:.3e} on some step");
    }
    if report.guarantee_voided {
        eprintln!(
            "warning: the speed limit cut u on some steps: d𝒱/dt ≤ 0 is not guaranteed there"
        );
    }
    if let Some(path) = &args.csv {
        write(path, &format::steps_csv(&report))?;
    }
    if let Some(path) = &args.svg {
        let frames = format::network_frames(&model, &sim);
        let last = frames.len().saturating_sub(1);
        let panels = if last == 0 {
            vec![0]
        } else {
            vec![0, last / 2, last]
        };
        write(path, &parasdm::svg::network_svg(&frames, &panels))?;
        let t: Vec<f64> = report.steps.iter().map(|s| s.t).collect();
        let v: Vec<f64> = report.steps.iter().map(|s| s.lyapunov).collect();
        let f: Vec<f64> = report.steps.iter().map(|s| s.grad_norm).collect();
        let plot = companion(path);
        write(&plot, &parasdm::svg::lyapunov_svg(&t, &v, &f))?;
        if !args.quiet {
            eprintln!("wrote {} and {}", path.display(), plot.display());
        }
    }
    let mut text = serde_json::to_string_pretty(&report).map_err(|e| {
        eprintln!("error: cannot serialise the result: {e}");
        Failure(3)
    })?;
    text.push('\n');
    match &args.out {
        Some(path) => write(path, &text),
        None => {
            print!("{text}");
            Ok(())
        }
    }
}
