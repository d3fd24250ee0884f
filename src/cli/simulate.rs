//! `parasdm simulate`: the closed loop of a `uav_network` file, of a `clustering` file whose
//! points move (dynamic clustering / coverage), or of a `tabular` file with prescribed or
//! manipulable blocks; see docs/cli.md.

use std::path::{Path, PathBuf};

use parasdm::dynamics::{BranchSearch, ControlLaw, Simulation, SimulationSettings, Stop};
use parasdm::format::{self, LawSpec, ModelFile, NamedModel, SimulationReport, SolverSection};
use parasdm::model::Zone;
use parasdm::render::svg::{Labels, NetworkFrame};
use serde::Serialize;

use super::{report_format_error, report_run_error, write_or_emit, write_viewer, Failure};

/// Flags of `parasdm simulate`.
#[derive(Debug, clap::Args)]
pub struct SimulateArgs {
    /// Model file (JSON, kind `uav_network`, `clustering` with moving points, or `tabular`
    /// with prescribed or manipulable blocks)
    pub file: PathBuf,
    /// Write the JSON result here instead of standard output
    #[arg(long, short)]
    pub out: Option<PathBuf>,
    /// Write the step records as CSV here
    #[arg(long)]
    pub csv: Option<PathBuf>,
    /// Write the network picture here, and 𝒱(t), ‖F(t)‖ next to it (NAME-lyapunov.svg)
    #[arg(long)]
    pub svg: Option<PathBuf>,
    /// Times of the picture's panels, comma separated, each drawn at the nearest output
    /// frame (default: first, middle and last frame)
    #[arg(
        long,
        value_delimiter = ',',
        value_name = "T1,T2,...",
        allow_negative_numbers = true
    )]
    pub times: Vec<f64>,
    /// Write an animated viewer of the run here: one self-contained HTML file (no network)
    #[arg(long)]
    pub html: Option<PathBuf>,
    /// Final time (overrides solver.horizon)
    #[arg(long, allow_negative_numbers = true)]
    pub horizon: Option<f64>,
    /// Control law (overrides solver.law; default tracking)
    #[arg(long, value_enum)]
    pub law: Option<format::LawSpec>,
    /// Gain K of the tracking law (overrides solver.gain)
    #[arg(long, allow_negative_numbers = true)]
    pub gain: Option<f64>,
    /// Sampling period h of the tracking law (overrides solver.sampling_period)
    #[arg(long, allow_negative_numbers = true)]
    pub sampling_period: Option<f64>,
    /// Search for lower branches of local optima every PERIOD and fly to them (the
    /// continuous tracking law; overrides solver.branch_search's period)
    #[arg(long, value_name = "PERIOD", allow_negative_numbers = true)]
    pub branch_search: Option<f64>,
    /// Relative margin of the branch search's switching rule (overrides
    /// solver.branch_search.margin; default 1e-4)
    #[arg(long, value_name = "M", allow_negative_numbers = true)]
    pub branch_margin: Option<f64>,
    /// Gain of the branch search's flight to a new branch (overrides
    /// solver.branch_search.transfer_gain; default the tracking law's gain)
    #[arg(long, value_name = "K", allow_negative_numbers = true)]
    pub branch_transfer_gain: Option<f64>,
    /// No branch search, even where the file asks for one
    #[arg(long, conflicts_with_all = ["branch_search", "branch_margin", "branch_transfer_gain"])]
    pub no_branch_search: bool,
    /// Gain K0 of the Lyapunov law (overrides solver.k0)
    #[arg(long, allow_negative_numbers = true)]
    pub k0: Option<f64>,
    /// Route of the constrained policy solves, for files with a `capacity` (overrides
    /// solver.route; default fast)
    #[arg(long, value_enum)]
    pub route: Option<parasdm::capacity::PolicyRoute>,
    /// No progress messages on stderr (warnings are still printed)
    #[arg(long, short)]
    pub quiet: bool,
}

/// What the picture of a tabular file calls its nodes.
const TABULAR: Labels = Labels {
    source: "state",
    relay: "manipulable state",
};

fn write(path: &Path, text: &str) -> Result<(), Failure> {
    write_or_emit(Some(path), text)
}

/// `out.svg` → `out-lyapunov.svg`.
fn companion(path: &Path) -> PathBuf {
    let stem = path
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_else(|| "simulation".into());
    path.with_file_name(format!("{stem}-lyapunov.svg"))
}

/// The file's simulation settings with the command line's horizon.
fn settings(args: &SimulateArgs, parsed: &ModelFile) -> Result<SimulationSettings, Failure> {
    let section = parsed.solver();
    let mut settings = format::simulation_settings_from(section);
    settings.law = law(args, section)?;
    settings.branch_search = branch_search(args, section, settings.law)?;
    if let Some(route) = args.route {
        settings.policy.route = route;
    }
    if let Some(h) = args.horizon {
        format::set_horizon(&mut settings, section, h);
    }
    if let Some(t) = args
        .times
        .iter()
        .find(|t| !(t.is_finite() && **t >= 0.0 && **t <= settings.horizon))
    {
        eprintln!(
            "error: --times: {t} is outside the simulated interval [0, {}]",
            settings.horizon
        );
        return Err(Failure(2));
    }
    Ok(settings)
}

/// The file's law with the command line's `--law`, `--gain`, `--sampling-period` and `--k0`;
/// a switch of law drops the file's gains of the other one, a flag of the law not run is an
/// error.
fn law(args: &SimulateArgs, section: Option<&SolverSection>) -> Result<ControlLaw, Failure> {
    let mut sec = section.cloned().unwrap_or_default();
    if let Some(law) = args.law {
        if sec.law.unwrap_or(LawSpec::Tracking) != law {
            (sec.gain, sec.sampling_period, sec.k0) = (None, None, None);
        }
        sec.law = Some(law);
    }
    let tracking = sec.law.unwrap_or(LawSpec::Tracking) == LawSpec::Tracking;
    let misplaced = if tracking {
        args.k0
            .map(|_| "--k0 is the gain of the Lyapunov law: add --law lyapunov")
    } else if args.gain.is_some() || args.sampling_period.is_some() {
        Some("--gain and --sampling-period belong to the tracking law, which --law lyapunov replaces")
    } else {
        None
    };
    if let Some(reason) = misplaced {
        eprintln!("error: {reason}");
        return Err(Failure(2));
    }
    sec.gain = args.gain.or(sec.gain);
    sec.sampling_period = args.sampling_period.or(sec.sampling_period);
    sec.k0 = args.k0.or(sec.k0);
    Ok(format::law_from(&sec))
}

/// The file's branch search with `--branch-search`, `--branch-margin`,
/// `--branch-transfer-gain` and `--no-branch-search`: only under the continuous tracking law (a file's search is dropped
/// with a note on stderr under `--law lyapunov` or `--sampling-period`, a flag of it is then an error).
fn branch_search(
    args: &SimulateArgs,
    section: Option<&SolverSection>,
    law: ControlLaw,
) -> Result<Option<BranchSearch>, Failure> {
    let flagged = args.branch_search.is_some()
        || args.branch_margin.is_some()
        || args.branch_transfer_gain.is_some();
    if !matches!(law, ControlLaw::Tracking { sampling: None, .. }) {
        if flagged {
            eprintln!("error: --branch-search, --branch-margin and --branch-transfer-gain belong to the continuous tracking law (no --law lyapunov, no --sampling-period)");
            return Err(Failure(2));
        }
        if section.is_some_and(|s| s.branch_search.is_some()) {
            eprintln!("note: the file's solver.branch_search runs under the continuous tracking law only; this run (--law lyapunov or --sampling-period) goes without it");
        }
        return Ok(None);
    }
    if args.no_branch_search {
        return Ok(None);
    }
    let file = section
        .and_then(|s| s.branch_search.as_ref())
        .map(format::branch_search_from);
    let search = match (args.branch_search, file) {
        (Some(period), Some(file)) => Some(file.period(period)),
        (Some(period), None) => Some(BranchSearch::every(period)),
        (None, file) => file,
    };
    match search {
        Some(mut search) => {
            if let Some(margin) = args.branch_margin {
                search = search.margin(margin);
            }
            if let Some(gain) = args.branch_transfer_gain {
                search = search.transfer_gain(Some(gain));
            }
            Ok(Some(search))
        }
        None if flagged => {
            eprintln!("error: --branch-margin and --branch-transfer-gain need --branch-search PERIOD (or the file's solver.branch_search)");
            Err(Failure(2))
        }
        None => Ok(None),
    }
}

/// Indices of the frames nearest to `times` (default: first, middle, last); a time after the
/// last frame (the run stopped early) is skipped with a warning.
fn panels(frames: &[NetworkFrame], times: &[f64]) -> Vec<usize> {
    let last = frames.len().saturating_sub(1);
    if times.is_empty() {
        return if last == 0 {
            vec![0]
        } else {
            vec![0, last / 2, last]
        };
    }
    let end = frames.last().map_or(0.0, |f| f.t);
    let tolerance = frames.get(1).map_or(0.0, |f| 0.5 * f.t);
    times
        .iter()
        .filter_map(|&t| {
            if t > end + tolerance {
                eprintln!("warning: no frame near t = {t}: the run ended at t = {end}");
                return None;
            }
            (0..frames.len())
                .min_by(|&i, &j| (frames[i].t - t).abs().total_cmp(&(frames[j].t - t).abs()))
        })
        .collect()
}

/// Runs the closed loop.
fn run_loop(
    args: &SimulateArgs,
    model: &dyn NamedModel,
    settings: &SimulationSettings,
) -> Result<Simulation, Failure> {
    let file = &args.file;
    if !args.quiet {
        eprintln!(
            "simulating {} to t = {} (β = {}, {}) ...",
            file.display(),
            settings.horizon,
            settings.beta,
            settings.law
        );
    }
    let constraints = model.constraints();
    if !args.quiet && !constraints.is_empty() {
        eprintln!(
            "with {} capacity constraints ({:?} route)",
            constraints.len(),
            settings.policy.route
        );
    }
    if let Some(exclusion) = model.exclusion().filter(|_| !args.quiet) {
        eprintln!(
            "with {} no-fly zones and a minimum separation of {}",
            exclusion.zones().len(),
            exclusion.min_separation()
        );
    }
    let sim = format::simulator(model, settings)
        .run()
        .map_err(|e| report_run_error("simulating", file, model, &e))?;
    Ok(sim)
}

/// Writes the CSV, the pictures and the JSON report.
fn write_outputs<F: Serialize>(
    args: &SimulateArgs,
    mut report: SimulationReport<F>,
    frames: &[NetworkFrame],
    (labels, zones): (Labels, &[Zone]),
    name: Option<&str>,
) -> Result<(), Failure> {
    report.model = name.map(str::to_string);
    if let Stop::BlowUp { t, reason, .. } = &report.stop {
        eprintln!("warning: the run stopped at t = {t} before the horizon: {reason}");
    }
    if let Some(excess) = report.max_constraint_excess.filter(|&e| e > 1e-6) {
        eprintln!("warning: a capacity was exceeded by up to {excess:.3e} on some step");
    }
    if let Some(e) = report.exclusion.as_ref().filter(|e| e.violations > 0) {
        eprintln!(
            "warning: {} steps ended violating the exclusion constraints (worst margin {:.3e})",
            e.violations,
            e.worst_margin.unwrap_or(f64::NAN)
        );
    }
    if report.guarantee_voided {
        let cut = report.steps.iter().filter(|s| s.saturated).count();
        eprintln!(
            "warning: the speed limit cut u on {cut} of {} steps: the law's guarantee (d𝒱/dt ≤ 0, or F decaying as e^(-Kt)) does not hold there",
            report.steps.len()
        );
    }
    if let Some(path) = &args.csv {
        write(path, &format::steps_csv(&report))?;
    }
    if let Some(path) = &args.svg {
        let shown = panels(frames, &args.times);
        write(
            path,
            &parasdm::render::svg::network_svg_with_zones(frames, &shown, labels, zones),
        )?;
        let t: Vec<f64> = report.steps.iter().map(|s| s.t).collect();
        let v: Vec<f64> = report.steps.iter().map(|s| s.free_energy).collect();
        let f: Vec<f64> = report.steps.iter().map(|s| s.grad_norm).collect();
        let plot = companion(path);
        write(&plot, &parasdm::render::svg::lyapunov_svg(&t, &v, &f))?;
        if !args.quiet {
            eprintln!("wrote {} and {}", path.display(), plot.display());
        }
    }
    let mut text = serde_json::to_string_pretty(&report).map_err(|e| {
        eprintln!("error: cannot serialise the result: {e}");
        Failure(3)
    })?;
    text.push('\n');
    if let Some(path) = &args.html {
        write_viewer(path, &text, args.quiet)?;
    }
    write_or_emit(args.out.as_deref(), &text)
}

pub fn run(args: SimulateArgs) -> Result<(), Failure> {
    let file = &args.file;
    let parsed = format::load(file).map_err(|e| report_format_error(file, &e))?;
    let settings = settings(&args, &parsed)?;
    match &parsed {
        ModelFile::UavNetwork(spec) => {
            let model = spec.compile().map_err(|e| report_format_error(file, &e))?;
            let sim = run_loop(&args, &model, &settings)?;
            let report = format::simulation_report(&model, &sim);
            let frames = format::network_frames(&model, &sim);
            let zones = model.exclusion().map_or(&[][..], |e| e.zones());
            write_outputs(&args, report, &frames, (Labels::UAV, zones), parsed.name())
        }
        ModelFile::Clustering(spec) => {
            let model = spec.compile().map_err(|e| report_format_error(file, &e))?;
            let sim = run_loop(&args, &model, &settings)?;
            let report = format::coverage_report(&model, &sim);
            let frames = format::coverage_frames(&model, &sim);
            write_outputs(
                &args,
                report,
                &frames,
                (Labels::CLUSTERING, &[]),
                parsed.name(),
            )
        }
        ModelFile::Tabular(spec) => {
            let model = spec
                .compile_for_simulation()
                .map_err(|e| report_format_error(file, &e))?;
            let sim = run_loop(&args, &model, &settings)?;
            let report = format::tabular_report(&model, &sim);
            let frames = format::tabular_frames(&model, &sim);
            if args.svg.is_some() && frames.is_empty() {
                eprintln!(
                    "error: --svg draws states whose parameters are positions [x, y]; the states of {} are not",
                    file.display()
                );
                return Err(Failure(2));
            }
            write_outputs(&args, report, &frames, (TABULAR, &[]), parsed.name())
        }
        _ => {
            eprintln!(
                "error: `parasdm simulate` needs a file of kind `uav_network`, `clustering` or `tabular`; {} is `{}`",
                file.display(),
                parsed.kind()
            );
            Err(Failure(1))
        }
    }
}
