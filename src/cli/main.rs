//! `parasdm`: validate and solve parameterized Markov decision problems described in JSON.

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use clap::{Parser, Subcommand};
use parasdm::capacity::PolicyRoute;
use parasdm::format::{self, FormatError, ModelFile, NamedModel};

mod simulate;

const EXIT_CODES: &str = "\
Exit codes:
  0  success
  1  invalid model file (not JSON, wrong shape, or failed validation)
  2  usage error (unknown command or flag, bad flag value)
  3  solver failure (e.g. the free energy diverges at this β, no convergence)
  4  I/O error (a file could not be read or written)";

/// Parameterized MDPs solved with maximum-entropy (soft) Bellman iteration.
#[derive(Debug, Parser)]
#[command(name = "parasdm", version, about, after_help = EXIT_CODES)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Print the JSON Schema (draft 2020-12) of model files
    #[command(after_help = EXIT_CODES)]
    Schema,
    /// Check model files; print a one-line summary per valid file, every problem otherwise
    #[command(after_help = EXIT_CODES)]
    Validate {
        /// Model files (JSON)
        #[arg(required = true)]
        files: Vec<PathBuf>,
    },
    /// Solve a model and write the result as JSON: a model with manipulable parameters is
    /// annealed (solver.annealing, or the defaults), any other is solved at one β
    #[command(after_help = EXIT_CODES)]
    Solve {
        /// Model file (JSON)
        file: PathBuf,
        /// Solve at this one β with the parameters as given, without annealing (overrides the
        /// file's solver.beta; default 1)
        #[arg(long, allow_negative_numbers = true)]
        beta: Option<f64>,
        /// Tolerance on the Bellman residual (overrides solver.tolerance)
        #[arg(long, allow_negative_numbers = true)]
        tolerance: Option<f64>,
        /// Iteration cap (overrides solver.max_iterations)
        #[arg(long)]
        max_iterations: Option<usize>,
        /// Fixed-point method (overrides solver.method)
        #[arg(long, value_enum)]
        method: Option<parasdm::soft::Method>,
        /// Route of the constrained policy solves, for files with constraints (overrides
        /// solver.route; default fast)
        #[arg(long, value_enum)]
        route: Option<PolicyRoute>,
        /// Write the result here instead of standard output
        #[arg(long, short)]
        out: Option<PathBuf>,
        /// Write a viewer of the annealing path here: one self-contained HTML file
        #[arg(long)]
        html: Option<PathBuf>,
        /// No progress bar while annealing (there is none when stderr is not a terminal)
        #[arg(long, short)]
        quiet: bool,
    },
    /// Simulate a `uav_network` file, or a `clustering` file with moving points, in closed
    /// loop (the feedback law u(F)) and write the step records and trajectory as JSON; a
    /// blow-up of the law is a flagged stop (exit 0)
    #[command(after_help = EXIT_CODES)]
    Simulate(simulate::SimulateArgs),
    /// List the bundled model files (models/*.json), one line each
    #[command(after_help = EXIT_CODES)]
    Models {
        /// Directory to list (default: ./models if it exists, else the crate's models/)
        #[arg(long)]
        dir: Option<PathBuf>,
    },
}

/// A failure with its exit code; the message is already printed.
struct Failure(u8);

fn main() -> ExitCode {
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Schema => emit(&format::schema_json()),
        Command::Validate { files } => validate(&files),
        Command::Solve {
            file,
            beta,
            tolerance,
            max_iterations,
            method,
            route,
            out,
            html,
            quiet,
        } => solve(
            &file,
            {
                let mut options = format::SolveOptions::default();
                options.beta = beta;
                options.tolerance = tolerance;
                options.max_iterations = max_iterations;
                options.method = method;
                options.route = route;
                options
            },
            Outputs {
                out: out.as_deref(),
                html: html.as_deref(),
            },
            quiet,
        ),
        Command::Models { dir } => models(dir),
        Command::Simulate(args) => simulate::run(args),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(Failure(code)) => ExitCode::from(code),
    }
}

/// Prints a format error to stderr, one line per problem, and returns its exit code.
/// The exit code of a failed run: 2 for settings the engine refuses, 3 for anything else.
fn exit_code(e: &parasdm::Error) -> u8 {
    match e.category() {
        parasdm::ErrorCategory::Settings => 2,
        _ => 3,
    }
}

/// Prints a failed solve or simulation of `file` (the error, then the names of the states and
/// actions it names by index) and returns its exit code.
fn report_run_error(
    doing: &str,
    file: &Path,
    model: &dyn NamedModel,
    e: &parasdm::Error,
) -> Failure {
    eprintln!("error: {doing} {} failed: {e}", file.display());
    if let Some(names) = model.name_subjects(e) {
        eprintln!("  where {names}");
    }
    Failure(exit_code(e))
}

fn report_format_error(file: &Path, e: &FormatError) -> Failure {
    match e {
        FormatError::Io { .. } => {
            eprintln!("error: {e}");
            Failure(4)
        }
        _ => {
            let problems = e.problems();
            eprintln!(
                "error: {} is invalid ({} problem{}):",
                file.display(),
                problems.len(),
                if problems.len() == 1 { "" } else { "s" }
            );
            for p in problems {
                eprintln!("  {p}");
            }
            Failure(1)
        }
    }
}

fn load_and_build(file: &Path) -> Result<(ModelFile, Box<dyn format::NamedModel>), Failure> {
    let parsed = format::load(file).map_err(|e| report_format_error(file, &e))?;
    let built = parsed.build().map_err(|e| report_format_error(file, &e))?;
    Ok((parsed, built))
}

fn validate(files: &[PathBuf]) -> Result<(), Failure> {
    let mut worst = 0u8;
    for file in files {
        let checked = format::load(file)
            .and_then(|parsed| parsed.check().map(|built| (parsed, built)))
            .map_err(|e| report_format_error(file, &e));
        match checked {
            Ok((parsed, (built, unannealed))) => {
                let n = built.constraints().len();
                let constraints = match n {
                    0 => String::new(),
                    1 => "; 1 policy constraint".into(),
                    n => format!("; {n} policy constraints"),
                };
                let placement = if unannealed {
                    " (the placement annealing is not run here: `parasdm solve` runs it)"
                } else {
                    ""
                };
                emit(&format!(
                    "ok: {} ({}): {}{constraints}{placement}\n",
                    file.display(),
                    parsed.kind(),
                    built.summary()
                ))?
            }
            Err(Failure(code)) => worst = worst.max(code),
        }
    }
    if worst == 0 {
        Ok(())
    } else {
        Err(Failure(worst))
    }
}

/// Where `parasdm solve` writes.
struct Outputs<'a> {
    out: Option<&'a Path>,
    html: Option<&'a Path>,
}

fn solve(
    file: &Path,
    options: format::SolveOptions,
    outputs: Outputs,
    quiet: bool,
) -> Result<(), Failure> {
    let (parsed, built) = load_and_build(file)?;
    let result = if format::anneals(built.as_ref(), &options) {
        solve_with_progress(&parsed, built.as_ref(), &options, quiet)
    } else {
        format::solve_file(&parsed, built.as_ref(), &options, &mut |_| {})
    };
    let report = match result {
        Ok(r) => r,
        Err(e) => return Err(report_run_error("solving", file, built.as_ref(), &e)),
    };
    for w in &report.warnings {
        eprintln!("warning: {w}");
    }
    let mut text = match serde_json::to_string_pretty(&report) {
        Ok(t) => t,
        Err(e) => {
            eprintln!("error: cannot serialise the result: {e}");
            return Err(Failure(3));
        }
    };
    text.push('\n');
    if let Some(path) = outputs.html {
        write_viewer(path, &text, quiet)?;
    }
    write_or_emit(outputs.out, &text)
}

/// Writes the viewer page of the report `text` ([`parasdm::render::html`]) to `path`.
fn write_viewer(path: &Path, text: &str, quiet: bool) -> Result<(), Failure> {
    let page = parasdm::render::html::report_page(text).map_err(|e| {
        eprintln!("error: cannot make the viewer: {e}");
        Failure(3)
    })?;
    write_or_emit(Some(path), &page)?;
    if !quiet {
        eprintln!("wrote {}", path.display());
    }
    Ok(())
}

/// Writes `text` to standard output; a closed pipe (e.g. `parasdm schema | head`) ends the
/// output quietly instead of panicking.
fn emit(text: &str) -> Result<(), Failure> {
    use std::io::Write;
    let mut stdout = std::io::stdout().lock();
    match stdout
        .write_all(text.as_bytes())
        .and_then(|()| stdout.flush())
    {
        Err(e) if e.kind() != std::io::ErrorKind::BrokenPipe => {
            eprintln!("error: cannot write to standard output: {e}");
            Err(Failure(4))
        }
        _ => Ok(()),
    }
}

/// Writes `text` to the file `path`, or to standard output without one.
fn write_or_emit(path: Option<&Path>, text: &str) -> Result<(), Failure> {
    match path {
        Some(path) => std::fs::write(path, text).map_err(|e| {
            eprintln!("error: cannot write {}: {e}", path.display());
            Failure(4)
        }),
        None => emit(text),
    }
}

/// Anneals (as [`format::solve_file`]) with an indicatif bar on stderr (one tick per β
/// step), unless `quiet` or stderr is not a terminal.
fn solve_with_progress(
    parsed: &ModelFile,
    model: &dyn format::NamedModel,
    options: &format::SolveOptions,
    quiet: bool,
) -> parasdm::Result<format::SolveReport> {
    use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};
    use std::io::IsTerminal;
    let settings = format::anneal_settings_from(parsed.solver());
    let steps = ((settings.beta_max / settings.beta_min).ln() / settings.growth.ln())
        .ceil()
        .clamp(0.0, 1e6) as u64
        + 1;
    let bar = if quiet || !std::io::stderr().is_terminal() {
        ProgressBar::hidden()
    } else {
        ProgressBar::with_draw_target(Some(steps), ProgressDrawTarget::stderr())
    };
    if let Ok(style) = ProgressStyle::with_template("{bar:40} {pos}/{len} β steps {msg}") {
        bar.set_style(style);
    }
    let report = format::solve_file(parsed, model, options, &mut |step| {
        bar.set_position(
            ((step.beta / settings.beta_min).ln() / settings.growth.ln()).round() as u64 + 1,
        );
        bar.set_message(format!(
            "β = {:.3e}, 𝒱 = {:.6e}, positions {}",
            step.beta, step.free_energy, step.distinct_positions
        ));
    });
    bar.finish_and_clear();
    report
}

fn models(dir: Option<PathBuf>) -> Result<(), Failure> {
    let dir = dir.unwrap_or_else(|| {
        let local = PathBuf::from("models");
        if local.is_dir() {
            local
        } else {
            Path::new(env!("CARGO_MANIFEST_DIR")).join("models")
        }
    });
    let entries = std::fs::read_dir(&dir).map_err(|e| {
        eprintln!("error: cannot list {}: {e}", dir.display());
        Failure(4)
    })?;
    let mut files: Vec<PathBuf> = entries
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|x| x == "json"))
        .collect();
    files.sort();
    if files.is_empty() {
        eprintln!("no model files (*.json) in {}", dir.display());
    }
    let width = files
        .iter()
        .filter_map(|f| f.file_stem().map(|s| s.to_string_lossy().chars().count()))
        .max()
        .unwrap_or(0);
    let mut worst = 0u8;
    for file in &files {
        let stem = file
            .file_stem()
            .map(|s| s.to_string_lossy().into_owned())
            .unwrap_or_default();
        match format::load(file) {
            Ok(parsed) => match parsed.build() {
                Ok(built) => {
                    let description = parsed
                        .description()
                        .map(|d| format!(" — {d}"))
                        .unwrap_or_default();
                    emit(&format!(
                        "{stem:width$}  {:8}  {}{description}\n",
                        parsed.kind(),
                        built.summary()
                    ))?;
                }
                Err(e) => {
                    emit(&format!(
                        "{stem:width$}  {:8}  INVALID ({} problems; run `parasdm validate {}`)\n",
                        parsed.kind(),
                        e.problems().len(),
                        file.display()
                    ))?;
                    worst = worst.max(1);
                }
            },
            Err(e) => {
                emit(&format!("{stem:width$}  {:8}  INVALID: {e}\n", "?"))?;
                worst = worst.max(1);
            }
        }
    }
    if worst == 0 {
        Ok(())
    } else {
        Err(Failure(worst))
    }
}
