//! Reading a simulation report (`parasdm simulate`): UAV network or coverage frames, step
//! records, the stop.

use std::collections::HashMap;

use serde::Deserialize;
use serde_json::Value;

use super::read::{flagged, series, shaded_zones_of, zones_of, ConstraintIn, Ordered};
use super::{
    Animation, Axis, Capacity, Event, Frame, Marks, Node, NodeKind, NodeLabels, ReportError, Series,
};

#[derive(Deserialize)]
struct StopIn {
    kind: String,
    #[serde(default)]
    t: Option<f64>,
    #[serde(default)]
    reason: Option<String>,
}

#[derive(Deserialize)]
struct StepIn {
    t: f64,
    #[serde(alias = "free_energy")]
    lyapunov: f64,
    #[serde(alias = "gradient_norm")]
    grad_norm: f64,
    control_norm: f64,
    #[serde(default)]
    saturated: Value,
    #[serde(default)]
    hessian_regularised: Value,
    #[serde(default)]
    tracking_error: Value,
}

#[derive(Deserialize)]
struct FrameIn {
    t: f64,
    #[serde(alias = "free_energy")]
    lyapunov: f64,
    #[serde(default)]
    uavs: Option<Vec<[f64; 2]>>,
    #[serde(default)]
    users: Option<Vec<[f64; 2]>>,
    #[serde(default)]
    base: Option<[f64; 2]>,
    #[serde(default)]
    routes: Option<Ordered<Option<String>>>,
    #[serde(default)]
    facilities: Option<Vec<[f64; 2]>>,
    #[serde(default)]
    points: Option<Vec<[f64; 2]>>,
    #[serde(default)]
    assignment: Option<Ordered<Option<String>>>,
    #[serde(default)]
    constraints: Option<Vec<ConstraintIn>>,
    #[serde(default)]
    environment: Value,
    /// Tabular frames: every block by owner name, `V*(s)` and the most likely actions.
    #[serde(default)]
    parameters: Option<Ordered<Vec<f64>>>,
    #[serde(default)]
    value: Option<Ordered<f64>>,
    #[serde(default)]
    policy: Option<Ordered<String>>,
}

#[derive(Deserialize)]
pub(super) struct SimulationIn {
    #[serde(default)]
    model: Option<String>,
    #[serde(default)]
    stop: Option<StopIn>,
    #[serde(default)]
    guarantee_voided: bool,
    #[serde(default)]
    steps: Vec<StepIn>,
    frames: Vec<FrameIn>,
    #[serde(default, alias = "exclusion_zones")]
    zones: Value,
    #[serde(default)]
    roles: Option<Ordered<String>>,
}

/// The curves of a number per record, `NaN` where it is missing; one curve per numeric field
/// of an object.
fn optional_curves(name: &str, x: &[f64], values: &[&Value]) -> Vec<Series> {
    let mut keys: Vec<Option<String>> = Vec::new();
    for v in values {
        match v {
            Value::Number(_) if !keys.contains(&None) => keys.push(None),
            Value::Object(map) => {
                for (k, field) in map {
                    if field.is_number() && !keys.contains(&Some(k.clone())) {
                        keys.push(Some(k.clone()));
                    }
                }
            }
            _ => {}
        }
    }
    keys.into_iter()
        .map(|key| Series {
            name: key
                .as_ref()
                .map_or(name.to_string(), |k| format!("{name}: {k}")),
            x: x.to_vec(),
            y: values
                .iter()
                .map(|v| {
                    let field = match &key {
                        None => Some(*v),
                        Some(k) => v.get(k),
                    };
                    field.and_then(Value::as_f64).unwrap_or(f64::NAN)
                })
                .collect(),
            log: true,
        })
        .collect()
}

/// The step curves, marks and stop event of a simulation report.
fn step_records(steps: &[StepIn]) -> (Vec<Series>, Vec<Marks>) {
    let x: Vec<f64> = steps.iter().map(|s| s.t).collect();
    let mut curves = vec![
        series(
            "𝒱",
            x.clone(),
            steps.iter().map(|s| s.lyapunov).collect(),
            false,
        ),
        series(
            "‖F‖",
            x.clone(),
            steps.iter().map(|s| s.grad_norm).collect(),
            true,
        ),
        series(
            "‖u‖",
            x.clone(),
            steps.iter().map(|s| s.control_norm).collect(),
            false,
        ),
    ];
    let tracking: Vec<&Value> = steps.iter().map(|s| &s.tracking_error).collect();
    curves.extend(optional_curves("tracking error", &x, &tracking));
    let marks = [
        (
            "saturated",
            steps.iter().map(|s| &s.saturated).collect::<Vec<_>>(),
        ),
        (
            "hessian_regularised",
            steps.iter().map(|s| &s.hessian_regularised).collect(),
        ),
    ]
    .into_iter()
    .filter_map(|(name, flags)| {
        let x: Vec<f64> = flags
            .iter()
            .zip(&x)
            .filter(|(f, _)| flagged(f))
            .map(|(_, &t)| t)
            .collect();
        (!x.is_empty()).then(|| Marks {
            name: name.into(),
            x,
            of: steps.len(),
        })
    })
    .collect();
    (curves, marks)
}

/// The positions of a frame, checked against the node counts of the first.
fn check_count(list: &[[f64; 2]], expected: usize, path: String) -> Result<(), ReportError> {
    if list.len() != expected {
        return Err(ReportError::new(
            path,
            format!("{} positions where frame 0 has {expected}", list.len()),
        ));
    }
    if list.iter().flatten().any(|v| !v.is_finite()) {
        return Err(ReportError::new(path, "positions must be finite numbers"));
    }
    Ok(())
}

/// How a report's frames place their nodes.
enum Layout {
    /// Users, UAVs and a base (`users`, `uavs`, `base`) or points and facilities (`points`,
    /// `facilities`): the kind's state names, numbered.
    Network {
        source_name: &'static str,
        sources: usize,
        relays: usize,
        sink: bool,
    },
    /// A tabular model: the states whose `parameters` are positions `[x, y]`, by name.
    Tabular,
}

/// The layout, legend words and nodes of a report whose first frame is `first`.
fn layout_of(
    first: &FrameIn,
    roles: Option<&Ordered<String>>,
) -> Result<(Layout, NodeLabels, Vec<Node>), ReportError> {
    let (labels, source_name, sources, relays, sink) =
        match (&first.uavs, &first.users, &first.facilities, &first.points) {
            (Some(uavs), Some(users), _, _) => (
                NodeLabels::new("user", "UAV", "base"),
                "user",
                users.len(),
                uavs.len(),
                first.base.is_some(),
            ),
            (_, _, Some(facilities), Some(points)) => (
                NodeLabels::new("point", "facility", "sink"),
                "point",
                points.len(),
                facilities.len(),
                false,
            ),
            _ => return tabular_layout(first, roles),
        };
    let relay_name = if source_name == "user" {
        "uav"
    } else {
        "facility"
    };
    let mut nodes: Vec<Node> = (1..=sources)
        .map(|i| Node {
            name: format!("{source_name}-{i}"),
            kind: NodeKind::Source,
        })
        .chain((1..=relays).map(|j| Node {
            name: format!("{relay_name}-{j}"),
            kind: NodeKind::Relay,
        }))
        .collect();
    if sink {
        nodes.push(Node {
            name: "base".into(),
            kind: NodeKind::Sink,
        });
    }
    let layout = Layout::Network {
        source_name,
        sources,
        relays,
        sink,
    };
    Ok((layout, labels, nodes))
}

/// The nodes of a tabular report: every state (a key of `value`) whose block is a position,
/// a relay if `roles` calls it manipulable, a sink if it has no action (terminal).
fn tabular_layout(
    first: &FrameIn,
    roles: Option<&Ordered<String>>,
) -> Result<(Layout, NodeLabels, Vec<Node>), ReportError> {
    let (Some(parameters), Some(value)) = (&first.parameters, &first.value) else {
        return Err(ReportError::new(
            "frames[0]",
            "a frame needs `uavs` and `users` (UAV network), `facilities` and `points` (coverage), or `parameters` and `value` (tabular)",
        ));
    };
    let nodes: Vec<Node> = value
        .0
        .iter()
        .filter(|(name, _)| parameters.get(name).is_some_and(|p| p.len() == 2))
        .map(|(name, _)| {
            let kind = if roles.and_then(|r| r.get(name)).map(String::as_str) == Some("manipulable")
            {
                NodeKind::Relay
            } else if first.policy.as_ref().is_some_and(|p| p.get(name).is_none()) {
                NodeKind::Sink
            } else {
                NodeKind::Source
            };
            Node {
                name: name.clone(),
                kind,
            }
        })
        .collect();
    if nodes.is_empty() {
        return Err(ReportError::new(
            "frames[0].parameters",
            "no state's parameter block is a position [x, y]: nothing to draw",
        ));
    }
    Ok((
        Layout::Tabular,
        NodeLabels::new("state", "manipulable state", "terminal state"),
        nodes,
    ))
}

/// The node positions of frame `k` (`f`) in `layout`.
fn positions_of(
    layout: &Layout,
    nodes: &[Node],
    k: usize,
    f: &FrameIn,
) -> Result<Vec<[f64; 2]>, ReportError> {
    let Layout::Network {
        source_name,
        sources,
        relays,
        sink,
    } = *layout
    else {
        let params = f.parameters.as_ref();
        return nodes
            .iter()
            .map(|n| {
                let path = format!("frames[{k}].parameters.{}", n.name);
                match params.and_then(|p| p.get(&n.name)).map(Vec::as_slice) {
                    Some(&[x, y]) => {
                        check_count(&[[x, y]], 1, path)?;
                        Ok([x, y])
                    }
                    _ => Err(ReportError::new(
                        path,
                        "frame 0 has a position [x, y] here, this one not",
                    )),
                }
            })
            .collect();
    };
    let (src, rel) = match (&f.users, &f.uavs, &f.points, &f.facilities) {
        (Some(users), Some(uavs), _, _) if source_name == "user" => (users, uavs),
        (_, _, Some(points), Some(facilities)) if source_name == "point" => (points, facilities),
        _ => {
            return Err(ReportError::new(
                format!("frames[{k}]"),
                "this frame is not of the same kind as frame 0",
            ))
        }
    };
    let (src_key, rel_key) = if source_name == "user" {
        ("users", "uavs")
    } else {
        ("points", "facilities")
    };
    check_count(src, sources, format!("frames[{k}].{src_key}"))?;
    check_count(rel, relays, format!("frames[{k}].{rel_key}"))?;
    let mut positions: Vec<[f64; 2]> = src.iter().chain(rel).copied().collect();
    if sink {
        let base = f.base.ok_or_else(|| {
            ReportError::new(
                format!("frames[{k}].base"),
                "frame 0 has a base, this one not",
            )
        })?;
        check_count(&[base], 1, format!("frames[{k}].base"))?;
        positions.push(base);
    }
    Ok(positions)
}

/// The animation of a simulation report.
pub(super) fn read(report: SimulationIn) -> Result<Animation, ReportError> {
    let Some(first) = report.frames.first() else {
        return Err(ReportError::new("frames", "the report has no frame"));
    };
    let (layout, labels, nodes) = layout_of(first, report.roles.as_ref())?;
    let tabular = matches!(layout, Layout::Tabular);
    let index: HashMap<&str, usize> = nodes
        .iter()
        .enumerate()
        .map(|(i, n)| (n.name.as_str(), i))
        .collect();
    let constrained: Vec<usize> = report
        .frames
        .iter()
        .find_map(|f| f.constraints.as_ref())
        .map(|list| {
            list.iter()
                .filter_map(|c| c.state.as_deref().and_then(|s| index.get(s).copied()))
                .collect()
        })
        .unwrap_or_default();
    let mut frames = Vec::with_capacity(report.frames.len());
    for (k, f) in report.frames.iter().enumerate() {
        let positions = positions_of(&layout, &nodes, k, f)?;
        let routes = f.routes.as_ref().or(f.assignment.as_ref());
        let next = routes
            .map(|r| {
                let mut next = vec![None; nodes.len()];
                for (from, to) in &r.0 {
                    let key = if f.routes.is_some() {
                        "routes"
                    } else {
                        "assignment"
                    };
                    let unknown = |name: &str| {
                        ReportError::new(
                            format!("frames[{k}].{key}.{from}"),
                            format!("`{name}` is not a node of this report"),
                        )
                    };
                    // a tabular state without a position is not drawn, nor its routes
                    let unplaced = |name: &str| {
                        tabular
                            && !index.contains_key(name)
                            && first.value.as_ref().is_some_and(|v| v.get(name).is_some())
                    };
                    if unplaced(from) || to.as_deref().is_some_and(unplaced) {
                        continue;
                    }
                    let s = *index.get(from.as_str()).ok_or_else(|| unknown(from))?;
                    next[s] = match to {
                        Some(to) => Some(*index.get(to.as_str()).ok_or_else(|| unknown(to))?),
                        None => None,
                    };
                }
                Ok::<_, ReportError>(next)
            })
            .transpose()?;
        let capacities = match &f.constraints {
            Some(list) => {
                let by_node: HashMap<usize, &ConstraintIn> = list
                    .iter()
                    .filter_map(|c| {
                        c.state
                            .as_deref()
                            .and_then(|s| index.get(s))
                            .map(|&i| (i, c))
                    })
                    .collect();
                constrained
                    .iter()
                    .map(|i| {
                        by_node.get(i).map_or(
                            Capacity {
                                load: f64::NAN,
                                bound: f64::NAN,
                                price: f64::NAN,
                            },
                            |c| Capacity {
                                load: c.load,
                                bound: c.bound,
                                price: c.price,
                            },
                        )
                    })
                    .collect()
            }
            None => Vec::new(),
        };
        let (environment, environment_opacity) =
            shaded_zones_of(&f.environment, &format!("frames[{k}].environment"))?
                .into_iter()
                .unzip();
        frames.push(Frame {
            at: f.t,
            value: f.lyapunov,
            positions,
            next,
            capacities,
            environment,
            environment_opacity,
            node_values: f.value.as_ref().map_or_else(Vec::new, |v| {
                nodes
                    .iter()
                    .map(|n| v.get(&n.name).copied().unwrap_or(f64::NAN))
                    .collect()
            }),
        });
    }
    if let Some(k) = frames.windows(2).position(|w| !(w[1].at >= w[0].at)) {
        return Err(ReportError::new(
            format!("frames[{}].t", k + 1),
            "frame times must not decrease",
        ));
    }
    let (series, marks) = step_records(&report.steps);
    let mut events = Vec::new();
    let mut notes = Vec::new();
    if let Some(stop) = &report.stop {
        if stop.kind != "horizon" {
            let reason = stop.reason.clone().unwrap_or_else(|| stop.kind.clone());
            if let Some(t) = stop.t {
                events.push(Event {
                    at: t,
                    label: format!("stop: {}", stop.kind.replace('_', " ")),
                });
            }
            notes.push(format!("The run stopped early: {reason}"));
        }
    }
    if report.guarantee_voided {
        notes
            .push("The speed limit cut u on some steps: d𝒱/dt ≤ 0 is not guaranteed there.".into());
    }
    Ok(Animation {
        title: report.model.unwrap_or_else(|| "simulation".into()),
        axis: Axis::Time,
        labels,
        nodes,
        frames,
        constrained,
        zones: zones_of(&report.zones, "zones")?,
        series,
        marks,
        events,
        notes,
    })
}
