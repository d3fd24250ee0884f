//! Reading a solve report (`parasdm solve`): the annealing path over β, or one solve.

use std::collections::HashMap;

use serde::Deserialize;
use serde_json::Value;

use super::read::{series, zones_of, ConstraintIn, Ordered};
use super::{Animation, Axis, Capacity, Event, Frame, Node, NodeKind, NodeLabels, ReportError};

#[derive(Deserialize)]
struct AnnealIn {
    beta: f64,
    #[serde(alias = "lyapunov")]
    free_energy: f64,
    #[serde(default)]
    hard_cost: Option<f64>,
    #[serde(default)]
    gradient_norm: Option<f64>,
    #[serde(default)]
    manipulable: Option<Vec<f64>>,
}

#[derive(Deserialize)]
struct PhaseIn {
    beta: f64,
    from: usize,
    to: usize,
}

#[derive(Deserialize)]
pub(super) struct SolveIn {
    #[serde(default)]
    model: Option<String>,
    beta: f64,
    #[serde(alias = "lyapunov")]
    free_energy: f64,
    value: Ordered<f64>,
    gradient: Ordered<Vec<f64>>,
    parameters: Ordered<Vec<f64>>,
    #[serde(default)]
    hard_policy: Option<Ordered<Option<String>>>,
    #[serde(default)]
    routes: Option<Ordered<Option<String>>>,
    #[serde(default)]
    anneal_log: Option<Vec<AnnealIn>>,
    #[serde(default)]
    phase_transitions: Option<Vec<PhaseIn>>,
    #[serde(default)]
    notes: Vec<String>,
    #[serde(default)]
    warnings: Vec<String>,
    #[serde(default)]
    constraints: Option<Vec<ConstraintIn>>,
    #[serde(default, alias = "exclusion_zones")]
    zones: Value,
}

/// The animation of a solve report.
pub(super) fn read(report: SolveIn) -> Result<Animation, ReportError> {
    let log = report.anneal_log.as_deref().unwrap_or_default();
    let positive = |beta: f64, path: String| {
        (beta > 0.0)
            .then_some(())
            .ok_or_else(|| ReportError::new(path, format!("β must be positive, got {beta}")))
    };
    positive(report.beta, "beta".into())?;
    for (k, step) in log.iter().enumerate() {
        positive(step.beta, format!("anneal_log[{k}].beta"))?;
    }
    if let Some(k) = log.windows(2).position(|w| w[1].beta < w[0].beta) {
        return Err(ReportError::new(
            format!("anneal_log[{}].beta", k + 1),
            "β must not decrease along the log",
        ));
    }
    let is_state = |name: &str| report.value.get(name).is_some();
    let terminal = |name: &str| {
        report
            .routes
            .as_ref()
            .and_then(|r| r.get(name))
            .or_else(|| report.hard_policy.as_ref().and_then(|h| h.get(name)))
            .is_some_and(Option::is_none)
    };
    let manipulable = |name: &str| report.gradient.get(name).is_some();
    let positioned = |name: &str| report.parameters.get(name).is_some_and(|p| p.len() == 2);
    // first hop: an action named after a positioned owner (clustering's facilities), else the
    // route's next state
    let first_hop = |name: &str| -> Option<&str> {
        let action = report
            .hard_policy
            .as_ref()
            .and_then(|h| h.get(name))
            .and_then(|a| a.as_deref())
            .filter(|a| positioned(a) && manipulable(a));
        action.or_else(|| {
            report
                .routes
                .as_ref()
                .and_then(|r| r.get(name))
                .and_then(|n| n.as_deref())
                .filter(|n| positioned(n))
        })
    };
    let targets: Vec<&str> = report
        .parameters
        .0
        .iter()
        .filter_map(|(name, _)| first_hop(name))
        .collect();
    let nodes: Vec<Node> = report
        .parameters
        .0
        .iter()
        .filter(|(name, p)| p.len() == 2 && (is_state(name) || manipulable(name)))
        .filter_map(|(name, _)| {
            let kind = if manipulable(name) {
                NodeKind::Relay
            } else if terminal(name) {
                // a terminal no route reaches (clustering's sink) is not a place; without
                // any routes every terminal is drawn
                if !targets.is_empty() && !targets.contains(&name.as_str()) {
                    return None;
                }
                NodeKind::Sink
            } else {
                NodeKind::Source
            };
            Some(Node {
                name: name.clone(),
                kind,
            })
        })
        .collect();
    if nodes.is_empty() {
        return Err(ReportError::new(
            "parameters",
            "no parameter block is a position [x, y]: nothing to draw",
        ));
    }
    let index: HashMap<&str, usize> = nodes
        .iter()
        .enumerate()
        .map(|(i, n)| (n.name.as_str(), i))
        .collect();
    let final_positions: Vec<[f64; 2]> = nodes
        .iter()
        .map(|n| {
            let p = &report
                .parameters
                .get(&n.name)
                .map_or(&[][..], |p| p.as_slice());
            [p[0], p[1]]
        })
        .collect();
    if final_positions.iter().flatten().any(|v| !v.is_finite()) {
        return Err(ReportError::new(
            "parameters",
            "positions must be finite numbers",
        ));
    }
    let next: Vec<Option<usize>> = nodes
        .iter()
        .map(|n| first_hop(&n.name).and_then(|t| index.get(t).copied()))
        .collect();
    let node_values: Vec<f64> = nodes
        .iter()
        .map(|n| report.value.get(&n.name).copied().unwrap_or(f64::NAN))
        .collect();
    // the manipulable components in layout order, block by block
    let blocks: Vec<(&str, usize)> = report
        .parameters
        .0
        .iter()
        .filter(|(name, _)| manipulable(name))
        .map(|(name, p)| (name.as_str(), p.len()))
        .collect();
    let width: usize = blocks.iter().map(|b| b.1).sum();
    let constrained: Vec<usize> = report
        .constraints
        .iter()
        .flatten()
        .filter_map(|c| c.state.as_deref().and_then(|s| index.get(s).copied()))
        .collect();
    let capacities: Vec<Capacity> = report
        .constraints
        .iter()
        .flatten()
        .filter(|c| c.state.as_deref().is_some_and(|s| index.contains_key(s)))
        .map(|c| Capacity {
            load: c.load,
            bound: c.bound,
            price: c.price,
        })
        .collect();
    let x: Vec<f64> = log.iter().map(|s| s.beta.log10()).collect();
    let path_known = !log.is_empty() && log.iter().all(|s| s.manipulable.is_some());
    let mut frames = Vec::new();
    if path_known {
        for (k, step) in log.iter().enumerate() {
            let values = step.manipulable.as_deref().unwrap_or_default();
            if values.len() != width {
                return Err(ReportError::new(
                    format!("anneal_log[{k}].manipulable"),
                    format!(
                        "{} components where the manipulable blocks have {width}",
                        values.len()
                    ),
                ));
            }
            let mut positions = final_positions.clone();
            let mut offset = 0;
            for &(name, len) in &blocks {
                if let (Some(&i), 2) = (index.get(name), len) {
                    positions[i] = [values[offset], values[offset + 1]];
                }
                offset += len;
            }
            frames.push(Frame {
                at: x[k],
                value: step.free_energy,
                positions,
                next: None,
                capacities: Vec::new(),
                environment: Vec::new(),
                environment_opacity: Vec::new(),
                node_values: Vec::new(),
            });
        }
    }
    let last = Frame {
        at: x.last().copied().unwrap_or(report.beta.log10()),
        value: report.free_energy,
        positions: final_positions,
        // a report without routes (a solve at one β) shows positions only
        next: next.iter().any(Option::is_some).then_some(next),
        capacities,
        environment: Vec::new(),
        environment_opacity: Vec::new(),
        node_values,
    };
    match frames.last_mut() {
        Some(f) => *f = last,
        None => frames.push(last),
    }
    let series = if log.is_empty() {
        Vec::new()
    } else {
        vec![
            series(
                "𝒱",
                x.clone(),
                log.iter().map(|s| s.free_energy).collect(),
                false,
            ),
            series(
                "hard cost",
                x.clone(),
                log.iter()
                    .map(|s| s.hard_cost.unwrap_or(f64::NAN))
                    .collect(),
                false,
            ),
            series(
                "‖∂𝒱/∂θ₂‖",
                x,
                log.iter()
                    .map(|s| s.gradient_norm.unwrap_or(f64::NAN))
                    .collect(),
                true,
            ),
        ]
    };
    let events = report
        .phase_transitions
        .iter()
        .flatten()
        .map(|p| Event {
            at: p.beta.log10(),
            label: format!("{} → {} positions", p.from, p.to),
        })
        .collect();
    let mut notes = report.notes;
    notes.extend(report.warnings);
    if !log.is_empty() && !path_known {
        notes.push(
            "The report's annealing log has no positions per β: the final positions are shown."
                .into(),
        );
    }
    // the legend's words from the node names: `point-3` → point
    let word = |kind: NodeKind, default: &str| {
        nodes
            .iter()
            .find(|n| n.kind == kind)
            .map(|n| {
                n.name
                    .trim_end_matches(|c: char| c.is_ascii_digit())
                    .trim_end_matches('-')
            })
            .filter(|w| !w.is_empty())
            .unwrap_or(default)
            .to_string()
    };
    let labels = NodeLabels {
        source: word(NodeKind::Source, "user"),
        relay: word(NodeKind::Relay, "facility"),
        sink: word(NodeKind::Sink, "base"),
    };
    Ok(Animation {
        title: report.model.unwrap_or_else(|| "annealing".into()),
        axis: Axis::LogBeta,
        labels,
        nodes,
        frames,
        constrained,
        zones: zones_of(&report.zones, "zones")?,
        series,
        marks: Vec::new(),
        events,
        notes,
    })
}
