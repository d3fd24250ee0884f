//! The `uav_network` kind: the paper's moving multi-UAV network ([`RelayNetwork::uav`]) and
//! what `parasdm simulate` writes about it.
//!
//! Users `x_i` and the aerial base `z` move by prescribed laws ([`Dynamics`]), the UAVs `y_j`
//! are steered by the feedback law `u(F)` (docs/math.md §4); every hop costs `‖ζ_s - ζ_{s'}‖²` and
//! `𝒱 = Σ_s V*(s)` (users and UAVs). A file lists the users and the base, or asks for a
//! seeded scenario (`"generate"`, [`UavScenario`]). The UAVs start at explicit
//! `uav_positions` or, given a count, at the static annealed solution of the frozen t = 0
//! snapshot (`"placement": "anneal"`, the default and the paper's) or spread over the users
//! by farthest-point sampling (`"placement": "spread"`). Started at the annealed optimum,
//! `F = 0` while the users move (α > 0): such runs need `solver.speed_limit` (and a fixed-step
//! integrator), otherwise they stop at once with the law's blow-up.
//!
//! An optional `exclusion` section ([`ExclusionSection`]) adds no-fly zones and a minimum
//! separation between UAVs (docs/math.md §11): the placement annealing and the simulation
//! keep the UAVs out of the zones and apart; explicit `uav_positions` that violate them are
//! rejected, annealed and spread starts are projected onto the feasible set.
//!
//! States are `user-1…`, `uav-1…` and the terminal `base`; actions `to-uav-1…`, `to-base`.
//!
//! ```
//! use parasdm::format::{self, ModelFile};
//! let text = r#"{"format": "parasdm/1", "kind": "uav_network",
//!   "users": [{"position": [0, 0], "dynamics": {"constant_velocity": {"velocity": [0.5, 0]}}},
//!             {"position": [2, 0]}],
//!   "base": {"position": [1, -2]}, "uav_positions": [[0.5, -1]],
//!   "solver": {"beta": 10, "horizon": 0.2, "output_interval": 0.1}}"#;
//! let ModelFile::UavNetwork(file) = format::parse(text)? else { unreachable!() };
//! let model = file.compile()?;
//! let settings = format::simulation_settings_from(file.solver.as_ref());
//! let sim = parasdm::dynamics::Simulator::new(&model).settings(settings).run()?;
//! let report = format::simulation_report(&model, &sim);
//! assert_eq!(report.frames.len(), 3);
//! assert_eq!(report.frames[0].routes.get("user-1").map(String::as_str), Some("uav-1"));
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use super::bundled::{finish, point, Named};
use super::checks::check_dynamics;
use super::constraints::{check_feasible, UavCapacity};
use super::error::{FormatError, Problem};
use super::exclusion::{
    check_starts, constraint_name, ExclusionRecord, ExclusionSection, ZoneSpec,
};
use super::limits;
use super::report::{constraint_records, ConstraintRecord, NamedMap};
use super::settings::{BranchSearchSpec, IntegratorSpec, LawSpec, SolverSection};
use super::simulation::{frames_with_parameters, report_with_frames, SimulationReport};
use super::{FormatVersion, NamedModel};
use crate::anneal::{AnnealSettings, Annealer};
use crate::capacity::Constraint;
use crate::dynamics::motion::Dynamics;
use crate::dynamics::{
    BranchSearch, ControlLaw, Integrator, Sampling, Simulation, SimulationSettings,
    DEFAULT_TRACKING_GAIN,
};
use crate::model::exclusion::Exclusion;
use crate::model::params::Role;
use crate::models::relay::{spread_out, RelayNetwork};
use crate::models::uav::{UavMotion, UavScenario};
use crate::render::svg::NetworkFrame;

/// The tag of the UAV kind: `"kind": "uav_network"`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum UavNetworkKind {
    /// The moving multi-UAV network.
    #[default]
    UavNetwork,
}

/// A user or the base: a position and an optional motion law (default: standing still).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct MovingPoint {
    /// Position `[x, y]` at t = 0.
    pub position: Vec<f64>,
    /// Motion law `ẋ = φ(x, t)`. Default: none.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub dynamics: Option<Dynamics>,
}

/// How UAVs given by a count start.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum Placement {
    /// At the static annealed solution of the frozen t = 0 snapshot (`solver.annealing`).
    #[default]
    Anneal,
    /// At users picked by farthest-point sampling (away from the optimum: F ≠ 0).
    Spread,
}

/// A seeded scenario ([`UavScenario`]): users uniform in `[0, side]²`, base below the square.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct GenerateSpec {
    /// Number of users (≥ 1).
    pub users: usize,
    /// Number of UAVs (≥ 1).
    pub uavs: usize,
    /// Seed of the positions and motions.
    pub seed: u64,
    /// Side of the square (> 0). Default 10.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub side: Option<f64>,
    /// Motion law.
    pub motion: UavMotion,
}

/// The moving multi-UAV network (`"kind": "uav_network"`), see the module docs.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct UavNetworkModel {
    /// Optional URI or path of the JSON Schema, for editors; ignored by the parser.
    #[serde(rename = "$schema", default, skip_serializing_if = "Option::is_none")]
    pub schema: Option<String>,
    /// The format version, always `"parasdm/1"`.
    pub format: FormatVersion,
    /// The model kind, `"uav_network"`.
    pub kind: UavNetworkKind,
    /// A short name for listings.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub name: Option<String>,
    /// A one-line description.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub description: Option<String>,
    /// The users (at least one), unless `generate` is given.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub users: Vec<MovingPoint>,
    /// The aerial base station (terminal), unless `generate` is given.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub base: Option<MovingPoint>,
    /// Number of UAVs (≥ 1), placed by `placement`. Give this or `uav_positions`
    /// (with `generate`: neither).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub uavs: Option<usize>,
    /// Explicit initial UAV positions `[x, y]`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub uav_positions: Option<Vec<Vec<f64>>>,
    /// Where UAVs given by a count start. Default: `anneal`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub placement: Option<Placement>,
    /// A seeded scenario instead of `users`, `base` and the UAVs.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub generate: Option<GenerateSpec>,
    /// Capacity of each UAV: a bound `c_j ≥ 0` on its expected inflow of traffic
    /// `Σ_{s,a} p(uav-j|s,a) μ(a|s)` (from users and other UAVs), one number for every UAV or
    /// one per UAV. With it the placement annealing and the simulation use the
    /// capacity-constrained fixed point (docs/math.md §7). Default: none.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub capacity: Option<UavCapacity>,
    /// No-fly zones the UAVs must stay out of and a minimum separation between them
    /// (docs/math.md §11), in the placement annealing and the simulation. Default: none.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub exclusion: Option<ExclusionSection>,
    /// Solver and simulation settings (β, `k0`, `integrator`, `time_step`, `horizon`,
    /// `output_interval`, `speed_limit`, `annealing` for the placement).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub solver: Option<SolverSection>,
}

fn names(users: usize, uavs: usize) -> (Vec<String>, Vec<String>) {
    let mut states: Vec<String> = (1..=users).map(|i| format!("user-{i}")).collect();
    states.extend((1..=uavs).map(|j| format!("uav-{j}")));
    states.push("base".into());
    let mut actions: Vec<String> = (1..=uavs).map(|j| format!("to-uav-{j}")).collect();
    actions.push("to-base".into());
    (states, actions)
}

fn non_negative(problems: &mut Vec<Problem>, path: &str, v: f64) {
    if !(v.is_finite() && v >= 0.0) {
        problems.push(Problem::new(
            path,
            format!("must be a finite number ≥ 0, got {v}"),
        ));
    }
}

/// Checks the speeds and the stop time of a generated scenario's motion.
fn check_motion(problems: &mut Vec<Problem>, motion: UavMotion) {
    match motion {
        UavMotion::Random { speed } => {
            non_negative(problems, "generate.motion.random.speed", speed);
        }
        UavMotion::StopAt { stop_time, speed } => {
            non_negative(problems, "generate.motion.stop_at.speed", speed);
            if !(stop_time.is_finite() && stop_time > 0.0) {
                problems.push(Problem::new(
                    "generate.motion.stop_at.stop_time",
                    format!("must be a positive finite time, got {stop_time}"),
                ));
            }
        }
        UavMotion::BaseFliesAway { speed } => {
            non_negative(problems, "generate.motion.base_flies_away.speed", speed);
        }
    }
}

impl UavNetworkModel {
    /// Validates the file (every problem with its JSON path) and compiles it; UAVs given by a
    /// count with `placement: anneal` are placed by annealing the t = 0 snapshot here.
    pub fn compile(&self) -> Result<Named<RelayNetwork>, FormatError> {
        self.compile_placed(true)
    }

    /// [`compile`](Self::compile) without the placement annealing: UAVs given by a count
    /// start spread over the users (what `parasdm validate` checks, cheaply).
    pub fn compile_unannealed(&self) -> Result<Named<RelayNetwork>, FormatError> {
        self.compile_placed(false)
    }

    /// Whether `placement: anneal` is annealed here.
    pub(super) fn anneals(&self) -> bool {
        self.placement.unwrap_or_default() == Placement::Anneal && self.uav_positions.is_none()
    }

    fn compile_placed(&self, anneal: bool) -> Result<Named<RelayNetwork>, FormatError> {
        let mut problems = Vec::new();
        if let Some(s) = &self.solver {
            s.validate("solver", &mut problems);
        }
        let anneal_settings = super::anneal_settings_from(self.solver.as_ref());
        let placement = self.placement.unwrap_or_default();
        let exclusion = self
            .exclusion
            .as_ref()
            .and_then(|e| e.resolve(&mut problems, "exclusion"));
        if let Some(g) = &self.generate {
            for (given, field) in [
                (!self.users.is_empty(), "users"),
                (self.base.is_some(), "base"),
                (self.uavs.is_some(), "uavs"),
                (self.uav_positions.is_some(), "uav_positions"),
            ] {
                if given {
                    problems.push(Problem::new(
                        field,
                        "not allowed with `generate` (the scenario makes it)",
                    ));
                }
            }
            if g.users == 0 {
                problems.push(Problem::new(
                    "generate.users",
                    "at least one user is needed",
                ));
            }
            if g.uavs == 0 {
                problems.push(Problem::new("generate.uavs", "at least one UAV is needed"));
            }
            let side = g.side.unwrap_or(10.0);
            if !(side.is_finite() && side > 0.0) {
                problems.push(Problem::new(
                    "generate.side",
                    format!("the side must be a positive finite number, got {side}"),
                ));
            }
            if side.is_finite() {
                limits::check_coordinate(&mut problems, "generate.side".into(), side);
            }
            check_motion(&mut problems, g.motion);
            let sized = limits::check_at_most(
                &mut problems,
                "generate.uavs",
                g.uavs,
                "UAVs",
                g.users,
                "users",
            ) && limits::check_transitions(
                &mut problems,
                "generate.users",
                g.users.saturating_add(g.uavs),
                g.uavs.saturating_add(1),
            );
            if !sized {
                return Err(FormatError::Invalid(problems));
            }
            let caps = self.capacities(&mut problems, g.users, g.uavs);
            if !problems.is_empty() {
                return Err(FormatError::Invalid(problems));
            }
            let scenario = UavScenario {
                users: g.users,
                uavs: g.uavs,
                side,
                seed: g.seed,
                motion: g.motion,
            };
            let mut model = scenario.build();
            if let Ok(net) = &model {
                let start = match placement {
                    Placement::Anneal if anneal => {
                        let snapshot = scenario.snapshot().map_err(|e| {
                            FormatError::Invalid(vec![Problem::new("", e.to_string())])
                        })?;
                        Some(anneal_snapshot(
                            &snapshot,
                            &caps,
                            &anneal_settings,
                            exclusion.as_ref(),
                        )?)
                    }
                    Placement::Anneal => None,
                    Placement::Spread => Some(projected(
                        net.relay_positions(&crate::ParaSdm::parameters(net)),
                        exclusion.as_ref(),
                    )?),
                };
                if let Some(start) = start {
                    model = Ok(net.clone().with_relays(start));
                }
            }
            let (states, actions) = names(g.users, g.uavs);
            return Ok(
                constrained(finish(problems, model, states, actions)?, caps)?
                    .with_exclusion(exclusion),
            );
        }
        if self.users.is_empty() {
            problems.push(Problem::new(
                "users",
                "at least one user is needed (or give `generate`)",
            ));
        }
        let mut users = Vec::new();
        let mut motion = Vec::new();
        for (i, u) in self.users.iter().enumerate() {
            if let Some(p) = point(&mut problems, format!("users[{i}].position"), &u.position) {
                users.push(p);
            }
            if let Some(d) = &u.dynamics {
                check_dynamics(&mut problems, &format!("users[{i}].dynamics"), d, 2);
            }
            motion.push(u.dynamics.clone());
        }
        let base = match &self.base {
            None => {
                problems.push(Problem::new(
                    "base",
                    "the base station is needed (or give `generate`)",
                ));
                None
            }
            Some(b) => {
                if let Some(d) = &b.dynamics {
                    check_dynamics(&mut problems, "base.dynamics", d, 2);
                }
                point(&mut problems, "base.position".into(), &b.position)
            }
        };
        let explicit = self.uav_positions.as_ref().map(|list| {
            list.iter()
                .enumerate()
                .filter_map(|(j, p)| point(&mut problems, format!("uav_positions[{j}]"), p))
                .collect::<Vec<_>>()
        });
        match (self.uavs, &self.uav_positions) {
            (None, None) => problems.push(Problem::new(
                "",
                "give `uavs` (a count) or `uav_positions` (initial positions)",
            )),
            (Some(0), _) => problems.push(Problem::new("uavs", "at least one UAV is needed")),
            (_, Some(l)) if l.is_empty() => problems.push(Problem::new(
                "uav_positions",
                "at least one position is needed",
            )),
            (Some(k), Some(l)) if k != l.len() => problems.push(Problem::new(
                "uavs",
                format!("uavs = {k} but `uav_positions` lists {} positions", l.len()),
            )),
            _ => {}
        }
        let Some(base) = base else {
            return Err(FormatError::Invalid(problems));
        };
        let k = self.uavs.or(explicit.as_ref().map(Vec::len)).unwrap_or(1);
        let sized = (explicit.is_some()
            || limits::check_at_most(&mut problems, "uavs", k, "UAVs", users.len(), "users"))
            && limits::check_transitions(
                &mut problems,
                "uavs",
                users.len().saturating_add(k),
                k.saturating_add(1),
            );
        if !sized {
            return Err(FormatError::Invalid(problems));
        }
        let caps = self.capacities(&mut problems, users.len(), k);
        if let (Some(e), Some(starts)) = (&exclusion, &explicit) {
            check_starts(&mut problems, e, starts, "exclusion");
        }
        if !problems.is_empty() {
            return Err(FormatError::Invalid(problems));
        }
        let start = match explicit {
            Some(positions) => positions,
            None if placement == Placement::Anneal && anneal => {
                let snapshot =
                    RelayNetwork::new(&users, spread_out(&users, k), base, 1.0, Role::Fixed)
                        .map_err(|e| FormatError::Invalid(vec![Problem::new("", e.to_string())]))?;
                anneal_snapshot(&snapshot, &caps, &anneal_settings, exclusion.as_ref())?
            }
            None => projected(spread_out(&users, k), exclusion.as_ref())?,
        };
        let model = RelayNetwork::uav(&users, motion, base, base_dynamics(self), start);
        let (states, actions) = names(users.len(), k);
        Ok(constrained(finish(problems, model, states, actions)?, caps)?.with_exclusion(exclusion))
    }

    /// The file's per-UAV capacities as constraints on the UAV states (with JSON paths).
    fn capacities(
        &self,
        problems: &mut Vec<Problem>,
        users: usize,
        uavs: usize,
    ) -> Vec<(Constraint, String)> {
        let states: Vec<usize> = (users..users + uavs).collect();
        self.capacity
            .as_ref()
            .map(|c| c.resolve(problems, &states))
            .unwrap_or_default()
    }
}

/// `starts` projected onto `exclusion`'s feasible set (unchanged without).
fn projected(
    mut starts: Vec<[f64; 2]>,
    exclusion: Option<&Exclusion>,
) -> Result<Vec<[f64; 2]>, FormatError> {
    if let Some(e) = exclusion {
        e.project(&mut starts).map_err(|err| {
            let what = match err {
                crate::Error::ExclusionUnreachable { constraint, .. } => {
                    constraint_name(constraint, "exclusion")
                }
                _ => String::new(),
            };
            FormatError::Invalid(vec![Problem::new(
                "placement",
                format!("the UAVs' starts cannot be moved out of the exclusion constraints ({what}): {err}"),
            )])
        })?;
    }
    Ok(starts)
}

/// UAV start positions from annealing the frozen t = 0 `snapshot` (users and base fixed), on
/// the capacity-constrained fixed point when `caps` is non-empty (checked feasible first),
/// kept out of the `exclusion` constraints.
fn anneal_snapshot(
    snapshot: &RelayNetwork,
    caps: &[(Constraint, String)],
    settings: &AnnealSettings,
    exclusion: Option<&Exclusion>,
) -> Result<Vec<[f64; 2]>, FormatError> {
    let problem = |e: crate::Error| {
        // the constrained fixed point has no exact divergence test (γ = 1): from a small β
        // the UAVs can be pulled into a near-critical cluster, where solves fail
        let hint = if caps.is_empty() {
            ""
        } else {
            "; with capacities, start solver.annealing.beta_start above the critical β (e.g. 1)"
        };
        FormatError::Invalid(vec![Problem::new(
            "placement",
            format!("annealing the t = 0 snapshot failed: {e}{hint}"),
        )])
    };
    if !caps.is_empty() {
        let (states, _) = names(snapshot.num_users(), snapshot.num_relays());
        check_feasible(snapshot, caps, |s| states[s].clone())?;
    }
    let list: Vec<Constraint> = caps.iter().map(|(c, _)| c.clone()).collect();
    let mut annealer = Annealer::new(snapshot)
        .settings(*settings)
        .constraints(&list);
    if let Some(e) = exclusion {
        annealer = annealer.exclusion(e);
    }
    let parameters = annealer.run().map_err(problem)?.parameters;
    Ok(snapshot.relay_positions(&parameters))
}

/// `model` with the capacities `caps` (checked feasible), labelled by their UAVs' names.
fn constrained(
    model: Named<RelayNetwork>,
    caps: Vec<(Constraint, String)>,
) -> Result<Named<RelayNetwork>, FormatError> {
    check_feasible(&model, &caps, |s| model.state_name(s).to_string())?;
    let labelled = caps
        .into_iter()
        .map(|(c, path)| match c {
            Constraint::Capacity { state, .. } => {
                let name = model.state_name(state).to_string();
                (c, name)
            }
            Constraint::Linear { .. } => (c, path),
        })
        .collect();
    Ok(model.with_constraints(labelled))
}

fn base_dynamics(m: &UavNetworkModel) -> Option<Dynamics> {
    m.base.as_ref().and_then(|b| b.dynamics.clone())
}

/// The control law of a `"solver"` section: `law` (default tracking) with its gain, `gain`
/// and `sampling_period` for the tracking law, `k0` for the Lyapunov law (defaults of
/// [`DEFAULT_TRACKING_GAIN`] and `K0 = 1`).
pub fn law_from(sec: &SolverSection) -> ControlLaw {
    match sec.law.unwrap_or(LawSpec::Tracking) {
        LawSpec::Tracking => ControlLaw::Tracking {
            gain: sec.gain.unwrap_or(DEFAULT_TRACKING_GAIN),
            sampling: sec.sampling_period.map(Sampling::every),
        },
        LawSpec::Lyapunov => ControlLaw::Lyapunov {
            k0: sec.k0.unwrap_or(1.0),
        },
    }
}

/// The branch search of a `"solver"` section's `branch_search` (the defaults of
/// [`BranchSearch::every`] where absent).
pub fn branch_search_from(spec: &BranchSearchSpec) -> BranchSearch {
    let mut search = BranchSearch::every(spec.period);
    if let Some(m) = spec.margin {
        search = search.margin(m);
    }
    if let Some(a) = spec.anneal {
        search = search.anneal(a);
    }
    if let Some(r) = spec.relocations {
        search = search.relocations(r);
    }
    search.transfer_gain(spec.transfer_gain)
}

/// Simulation settings from a file's `"solver"` section (defaults of
/// [`SimulationSettings`] where absent): the law ([`law_from`]), `horizon`, `output_interval` (default
/// horizon / 20), `speed_limit`, `branch_search` ([`branch_search_from`]), `integrator` with `time_step` (default 1e-2) for `euler` and
/// `rk4`, and the Bellman settings of [`settings_from`](super::settings_from) (β default 10).
pub fn simulation_settings_from(section: Option<&SolverSection>) -> SimulationSettings {
    let mut s = SimulationSettings::default().soft(super::settings_from(section));
    if let Some(beta) = section.and_then(|x| x.beta) {
        s.beta = beta;
    }
    let Some(sec) = section else {
        s.output_interval = s.horizon / 20.0;
        return s;
    };
    s.law = law_from(sec);
    s.branch_search = sec.branch_search.as_ref().map(branch_search_from);
    if let Some(h) = sec.horizon {
        s.horizon = h;
    }
    s.output_interval = sec.output_interval.unwrap_or(s.horizon / 20.0);
    s.speed_limit = sec.speed_limit;
    s.policy = super::policy_settings_from(Some(sec));
    let step = sec.time_step.unwrap_or(1e-2);
    match sec.integrator {
        Some(IntegratorSpec::Euler) => s.integrator = Integrator::Euler { step },
        Some(IntegratorSpec::Rk4) => s.integrator = Integrator::Rk4 { step },
        Some(IntegratorSpec::Adaptive) | None => {}
    }
    s
}

/// The network at an output time, by name.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct FrameRow {
    /// Time.
    pub t: f64,
    /// `𝒱`.
    pub free_energy: f64,
    /// UAV positions, `uav-1` first.
    pub uavs: Vec<[f64; 2]>,
    /// User positions, `user-1` first.
    pub users: Vec<[f64; 2]>,
    /// Base position.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub base: Option<[f64; 2]>,
    /// Next hop (state name) of every non-terminal state: its most probable action (the
    /// arg-min of Λ; with capacities, of the constrained policy).
    pub routes: NamedMap<String>,
    /// With capacities: each UAV's capacity, load (expected inflow) and price λ here.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub constraints: Option<Vec<ConstraintRecord>>,
}

/// The frames of `sim` as plain positions and next states (for [`crate::render::svg`]).
pub fn network_frames(model: &Named<RelayNetwork>, sim: &Simulation) -> Vec<NetworkFrame> {
    let net = model.inner();
    frames_with_parameters(net, sim, |f, params| {
        let at = |s: usize| {
            let z = params.zeta(s);
            [z[0], z[1]]
        };
        NetworkFrame {
            t: f.t,
            users: (0..net.num_users()).map(at).collect(),
            uavs: (0..net.num_relays())
                .map(|j| at(net.relay_state(j)))
                .collect(),
            base: Some(at(net.base_state())),
            next: f.routes.iter().map(|r| r.map(|a| net.target(a))).collect(),
            free_energy: f.free_energy,
            capacities: uav_capacities(model, &f.loads),
        }
    })
}

/// `[load, capacity]` of every UAV at `loads` (empty unless every UAV has a capacity).
fn uav_capacities(model: &Named<RelayNetwork>, loads: &[f64]) -> Vec<[f64; 2]> {
    let net = model.inner();
    let mut out = vec![[f64::NAN; 2]; net.num_relays()];
    for (c, &load) in model.constraints().iter().zip(loads) {
        if let Constraint::Capacity { state, capacity } = c {
            if let Some(j) = (0..net.num_relays()).find(|&j| net.relay_state(j) == *state) {
                out[j] = [load, *capacity];
            }
        }
    }
    if out.iter().any(|x| x[1].is_nan()) {
        return Vec::new();
    }
    out
}

/// The JSON result of `parasdm simulate` (model name left empty: the caller sets it).
pub fn simulation_report(model: &Named<RelayNetwork>, sim: &Simulation) -> SimulationReport {
    let records = frames_with_parameters(model.inner(), sim, |f, _| {
        (!f.loads.is_empty()).then(|| constraint_records(model, &f.loads, &f.prices))
    });
    let frames = network_frames(model, sim)
        .into_iter()
        .zip(records)
        .map(|(f, constraints)| FrameRow {
            t: f.t,
            free_energy: f.free_energy,
            routes: NamedMap(
                f.next
                    .iter()
                    .enumerate()
                    .filter_map(|(s, n)| {
                        n.map(|n| (model.state_name(s).to_string(), model.state_name(n).into()))
                    })
                    .collect(),
            ),
            uavs: f.uavs,
            users: f.users,
            base: f.base,
            constraints,
        })
        .collect();
    let mut report = report_with_frames(sim, frames);
    if let Some(e) = model.exclusion() {
        report.zones = e.zones().iter().map(ZoneSpec::from).collect();
        report.exclusion = Some(ExclusionRecord::of(e, sim));
    }
    report
}
