//! The optional `"exclusion"` section of a `uav_network` file: no-fly zones the UAVs must
//! stay out of and a minimum separation between any two UAVs ([`Exclusion`], docs/math.md
//! §11), and what a simulation report says about them.
//!
//! ```json
//! "exclusion": {
//!   "zones": [{"disc": {"centre": [5, 5], "radius": 1.5}},
//!             {"polygon": [[0, 0], [2, 0], [1, 1.5]]}],
//!   "min_separation": 0.5
//! }
//! ```
//!
//! A radius must be positive, a polygon convex and non-degenerate (either orientation), the
//! separation ≥ 0; each problem is reported with its JSON path. Explicit `uav_positions`
//! that violate a constraint are **rejected** (the path names the UAV, the message the zone
//! or the other UAV); UAVs placed by annealing or spread over the users are **projected**
//! onto the feasible set.

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use super::bundled::point;
use super::error::Problem;
use crate::dynamics::Simulation;
use crate::error::Error;
use crate::model::exclusion::{Exclusion, ExclusionConstraint, Zone};

/// A disc `{"centre": [x, y], "radius": r}`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct DiscSpec {
    /// Centre `[x, y]`.
    pub centre: Vec<f64>,
    /// Radius (> 0).
    pub radius: f64,
}

/// A no-fly zone: `{"disc": {…}}` or `{"polygon": [[x, y], …]}` (a convex polygon, its
/// vertices in order, either orientation).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case", deny_unknown_fields)]
pub enum ZoneSpec {
    /// A disc.
    Disc(DiscSpec),
    /// A convex polygon, at least three vertices `[x, y]`.
    Polygon(Vec<Vec<f64>>),
}

impl From<&Zone> for ZoneSpec {
    fn from(zone: &Zone) -> Self {
        match zone {
            Zone::Disc { centre, radius } => ZoneSpec::Disc(DiscSpec {
                centre: centre.to_vec(),
                radius: *radius,
            }),
            Zone::Polygon { vertices } => {
                ZoneSpec::Polygon(vertices.iter().map(|v| v.to_vec()).collect())
            }
        }
    }
}

/// The `"exclusion"` section (see the module docs).
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct ExclusionSection {
    /// No-fly zones. Default: none.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub zones: Vec<ZoneSpec>,
    /// Minimum distance between any two UAVs (≥ 0). Default: 0 (none).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub min_separation: Option<f64>,
}

impl ExclusionSection {
    /// The section as an [`Exclusion`], or `None` after recording every problem (with paths
    /// under `path`).
    pub(super) fn resolve(&self, problems: &mut Vec<Problem>, path: &str) -> Option<Exclusion> {
        let before = problems.len();
        let mut zones = Vec::new();
        for (i, z) in self.zones.iter().enumerate() {
            let at = format!("{path}.zones[{i}]");
            let zone =
                match z {
                    ZoneSpec::Disc(d) => point(problems, format!("{at}.disc.centre"), &d.centre)
                        .map(|centre| Zone::Disc {
                            centre,
                            radius: d.radius,
                        }),
                    ZoneSpec::Polygon(list) => list
                        .iter()
                        .enumerate()
                        .map(|(k, v)| point(problems, format!("{at}.polygon[{k}]"), v))
                        .collect::<Option<Vec<_>>>()
                        .map(|vertices| Zone::Polygon { vertices }),
                };
            let Some(zone) = zone else { continue };
            match Exclusion::new(vec![zone.clone()], 0.0) {
                Ok(_) => zones.push(zone),
                Err(Error::InvalidExclusion { reason, .. }) => {
                    let field = match z {
                        ZoneSpec::Disc(_) => format!("{at}.disc.radius"),
                        ZoneSpec::Polygon(_) => format!("{at}.polygon"),
                    };
                    problems.push(Problem::new(field, reason));
                }
                Err(e) => problems.push(Problem::new(at, e.to_string())),
            }
        }
        let separation = self.min_separation.unwrap_or(0.0);
        if !(separation.is_finite() && separation >= 0.0) {
            problems.push(Problem::new(
                format!("{path}.min_separation"),
                format!("must be a finite number ≥ 0, got {separation}"),
            ));
        }
        if problems.len() > before {
            return None;
        }
        match Exclusion::new(zones, separation) {
            Ok(e) => Some(e),
            Err(e) => {
                problems.push(Problem::new(path, e.to_string()));
                None
            }
        }
    }
}

/// Records a problem at `uav_positions[j]` for every UAV whose given start violates
/// `exclusion` (inside zone `path.zones[k]`, or closer than the separation to another UAV).
pub(super) fn check_starts(
    problems: &mut Vec<Problem>,
    exclusion: &Exclusion,
    starts: &[[f64; 2]],
    path: &str,
) {
    for (constraint, depth) in exclusion.violations(starts) {
        problems.push(match constraint {
            ExclusionConstraint::Zone { position, zone } => Problem::new(
                format!("uav_positions[{position}]"),
                format!("starts inside the no-fly zone {path}.zones[{zone}] (by {depth:.3e}); start it outside"),
            ),
            ExclusionConstraint::Separation { first, second } => Problem::new(
                format!("uav_positions[{second}]"),
                format!(
                    "starts {depth:.3e} too close to uav_positions[{first}] ({path}.min_separation = {})",
                    exclusion.min_separation()
                ),
            ),
        });
    }
}

/// The name of a constraint in a UAV file: UAVs by name, zones by path.
pub(super) fn constraint_name(constraint: ExclusionConstraint, path: &str) -> String {
    match constraint {
        ExclusionConstraint::Zone { position, zone } => {
            format!("uav-{} in {path}.zones[{zone}]", position + 1)
        }
        ExclusionConstraint::Separation { first, second } => format!(
            "uav-{} and uav-{} closer than {path}.min_separation",
            first + 1,
            second + 1
        ),
    }
}

/// What a simulation report says about the exclusion constraints.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ExclusionRecord {
    /// The minimum separation (0: none).
    pub min_separation: f64,
    /// Accepted steps that ended violating a constraint (0 unless a projection failed).
    pub violations: usize,
    /// Accepted steps on which the filter removed an inward component of a UAV's velocity.
    pub filtered_steps: usize,
    /// The worst margin over all steps (a length; ≥ 0: every constraint held throughout).
    pub worst_margin: Option<f64>,
}

impl ExclusionRecord {
    /// The record of `sim` under `exclusion`.
    pub fn of(exclusion: &Exclusion, sim: &Simulation) -> Self {
        Self {
            min_separation: exclusion.min_separation(),
            violations: sim.exclusion_violations,
            filtered_steps: sim.filtered_steps,
            worst_margin: sim
                .steps
                .iter()
                .filter_map(|s| s.exclusion_margin)
                .reduce(f64::min),
        }
    }
}
