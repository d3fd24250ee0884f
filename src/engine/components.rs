//! The strongly connected components of a model's support graph, in reverse topological
//! order (docs/math.md §10).
//!
//! The support graph has an edge `s → s'` whenever some admissible row of `s` has
//! `p(s'|s,a) > 0`. Its components, numbered so that every edge leaves a component for itself
//! or an *earlier* one, make `I - γP_μ` block lower-triangular for every policy μ:
//!
//! * `A x = b` is solved component by component in increasing order (sinks first):
//!   `A_CC x_C = b_C + γ Σ_{s' ∉ C} P_μ(C, s') x(s')`;
//! * `Aᵀ x = b` in decreasing order (sources first), pushing each solved component's flow
//!   `γ x(s) P_μ(s, s')` into the right-hand side of the later blocks.
//!
//! A **trivial** component (one state, no self-loop) has `A_CC = 1`; the others are
//! **cyclic**. The successor lists are the compiled entries themselves (the rows of a state
//! and the entries of a row are contiguous), so the decomposition reads the model's arrays
//! without building a graph. The support of a compiled model never changes (moving the
//! parameters re-evaluates costs only), so it is computed once per compiled model.

use crate::engine::block_triangular::DENSE_BLOCK_MAX;
use crate::engine::evaluation::LinearSolver;
use crate::model::compiled::CompiledModel;

/// Whether a solver works component by component of the support graph (docs/math.md §10)
/// or on the whole model at once; `decomposition` of [`SoftSettings`](crate::SoftSettings)
/// and [`HardSettings`](crate::HardSettings).
///
/// ```
/// use parasdm::{Decomposition, SoftSettings};
/// let settings = SoftSettings::default().decomposition(Decomposition::WholeModel);
/// assert_eq!(SoftSettings::default().decomposition, Decomposition::Auto);
/// # let _ = settings;
/// ```
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Decomposition {
    /// By components when the largest cyclic component holds at most half of the states and
    /// at most the dense-block limit (400 states), and no whole-model linear solver is forced
    /// (the `linear_solver` setting is `Auto`): layered models (relay networks, one-hop
    /// clustering, whose components are all trivial), solved level by level with one
    /// vectorised backup per run of trivial states; else the whole model (random sparse
    /// models: one giant component).
    #[default]
    Auto,
    /// Component by component, in reverse topological order.
    Components,
    /// The whole model as one system.
    WholeModel,
}

impl Decomposition {
    /// Whether this setting solves `model` by components (`Auto` decided from its
    /// components, computed once per compiled model, and the `linear_solver` setting).
    pub(crate) fn by_components(self, model: &CompiledModel, linear_solver: LinearSolver) -> bool {
        match self {
            Self::Components => true,
            Self::WholeModel => false,
            Self::Auto if linear_solver != LinearSolver::Auto => false,
            // a giant component decides it, often without the decomposition (random sparse
            // models); past it, the largest cyclic component holds at most half of the states
            Self::Auto if model.has_giant_component() => false,
            Self::Auto => model.components().largest_cyclic() <= DENSE_BLOCK_MAX,
        }
    }
}

/// Passes of [`giant_component_of_first_state`]'s backward marking before it gives up.
const GIANT_PASSES: usize = 16;

/// Whether the strongly connected component of state 0 is cyclic and holds more than half of
/// the states (then it is the largest cyclic component, and `Auto` keeps the whole model).
///
/// The component is `F ∩ B`: `F` the states reachable from 0 (a graph search), `B` those that
/// reach 0, found by in-place passes in state order that mark a state of `F` with a marked
/// successor (every state on a path from a state of `F` to 0 is in `F`). The reads of a pass
/// are independent of each other, unlike the chain of dependent reads of Tarjan's depth-first
/// search, so on large random models this costs a few sweeps where the decomposition costs
/// far more. It stops as soon as the count passes half of the states, and answers `false`
/// (undecided: the caller computes the decomposition) when a pass marks nothing new or after
/// [`GIANT_PASSES`] passes.
pub(crate) fn giant_component_of_first_state(model: &CompiledModel) -> bool {
    let n = model.num_states();
    if n < 2 {
        return false;
    }
    let rows = model.rows_ref();
    let edges = |s: usize| {
        let r = rows.rows(s);
        rows.row_entries[r.start] as usize..rows.row_entries[r.end] as usize
    };
    let mut forward = vec![false; n];
    let mut stack = vec![0u32];
    forward[0] = true;
    let mut reached = 1usize;
    while let Some(s) = stack.pop() {
        for k in edges(s as usize) {
            let t = model.successor(k);
            if !forward[t] {
                forward[t] = true;
                reached += 1;
                stack.push(t as u32);
            }
        }
    }
    if 2 * reached <= n {
        return false;
    }
    let mut backward = vec![false; n];
    backward[0] = true;
    let mut count = 1usize;
    for _ in 0..GIANT_PASSES {
        let before = count;
        for s in 0..n {
            if forward[s] && !backward[s] && edges(s).any(|k| backward[model.successor(k)]) {
                backward[s] = true;
                count += 1;
            }
        }
        if count >= 2 && 2 * count > n {
            return true;
        }
        if count == before {
            return false;
        }
    }
    false
}

/// A state never reached by the search yet.
const UNSEEN: u32 = u32::MAX;

/// The state of Tarjan's search: discovery index and low link of each state, the stack of
/// states of unfinished components, and the explicit call stack `(state, next entry)`.
struct Search {
    index: Vec<u32>,
    low: Vec<u32>,
    on_stack: Vec<bool>,
    stack: Vec<u32>,
    call: Vec<(u32, usize)>,
    counter: u32,
}

impl Search {
    /// Discovers `v`, whose successors start at entry `first_edge`.
    fn visit(&mut self, v: usize, first_edge: usize) {
        self.index[v] = self.counter;
        self.low[v] = self.counter;
        self.counter += 1;
        self.stack.push(v as u32);
        self.on_stack[v] = true;
        self.call.push((v as u32, first_edge));
    }
}

/// The components of a support graph (see the module docs).
#[derive(Debug, Clone)]
pub(crate) struct Components {
    /// The states grouped by component, components in reverse topological order.
    states: Vec<u32>,
    /// Component `c` is `states[start[c]..start[c + 1]]`.
    start: Vec<u32>,
    /// The component of each state.
    component_of: Vec<u32>,
    /// The position of each state within its component.
    local: Vec<u32>,
    /// Whether each component is cyclic (two states or more, or a self-loop).
    cyclic: Vec<bool>,
    /// The number of states of the largest cyclic component.
    largest_cyclic: usize,
    /// The layered schedule (see [`Step`]).
    schedule: Vec<Step>,
}

/// One step of the layered schedule of a decomposition.
///
/// The **level** of a component is 0 if no edge leaves it, else one more than the highest
/// level its edges enter. Components of one level never feed each other, so the schedule
/// lists the levels in increasing order, and within a level its cyclic components one by
/// one and its trivial states as runs of consecutive state numbers: a run's states depend
/// only on earlier steps, so one vectorised Jacobi backup over the run is exact (one pass
/// over contiguous rows instead of one scalar backup per state).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Step {
    /// The trivial states `first..end` (all of one level).
    Trivial { first: u32, end: u32 },
    /// Cyclic component `c`.
    Cyclic(u32),
}

impl Components {
    /// Tarjan's algorithm with an explicit stack (no recursion, so no depth limit), which
    /// emits the components in reverse topological order.
    pub fn new(model: &CompiledModel) -> Self {
        let n = model.num_states();
        let rows = model.rows_ref();
        // the successors of s are the entries of its (contiguous) rows
        let edges = |s: usize| {
            let r = rows.rows(s);
            rows.row_entries[r.start] as usize..rows.row_entries[r.end] as usize
        };
        let mut search = Search {
            index: vec![UNSEEN; n],
            low: vec![0; n],
            on_stack: vec![false; n],
            stack: Vec::new(),
            call: Vec::new(),
            counter: 0,
        };
        let mut states = Vec::with_capacity(n);
        let mut start = vec![0u32];
        let mut cyclic = Vec::new();
        for root in 0..n {
            if search.index[root] != UNSEEN {
                continue;
            }
            search.visit(root, edges(root).start);
            while let Some(&(v, next)) = search.call.last() {
                let v = v as usize;
                if next < edges(v).end {
                    if let Some(top) = search.call.last_mut() {
                        top.1 += 1;
                    }
                    let w = rows.succ[next] as usize;
                    if search.index[w] == UNSEEN {
                        search.visit(w, edges(w).start);
                    } else if search.on_stack[w] {
                        search.low[v] = search.low[v].min(search.index[w]);
                    }
                    continue;
                }
                search.call.pop();
                if let Some(&(u, _)) = search.call.last() {
                    let u = u as usize;
                    search.low[u] = search.low[u].min(search.low[v]);
                }
                if search.low[v] == search.index[v] {
                    // v is the root of a component: its states are on the stack above it
                    let first = states.len();
                    while let Some(w) = search.stack.pop() {
                        search.on_stack[w as usize] = false;
                        states.push(w);
                        if w as usize == v {
                            break;
                        }
                    }
                    let size = states.len() - first;
                    let self_loop = || rows.succ[edges(v)].iter().any(|&w| w as usize == v);
                    cyclic.push(size > 1 || self_loop());
                    start.push(states.len() as u32);
                }
            }
        }
        let mut component_of = vec![0u32; n];
        let mut local = vec![0u32; n];
        for c in 0..cyclic.len() {
            let members = &states[start[c] as usize..start[c + 1] as usize];
            for (i, &s) in members.iter().enumerate() {
                component_of[s as usize] = c as u32;
                local[s as usize] = i as u32;
            }
        }
        let largest_cyclic = (0..cyclic.len())
            .filter(|&c| cyclic[c])
            .map(|c| (start[c + 1] - start[c]) as usize)
            .max()
            .unwrap_or(0);
        let schedule = schedule(model, &states, &start, &component_of, &cyclic);
        Self {
            states,
            start,
            component_of,
            local,
            cyclic,
            largest_cyclic,
            schedule,
        }
    }

    /// The layered schedule: every step depends only on earlier ones (see [`Step`]).
    pub fn schedule(&self) -> &[Step] {
        &self.schedule
    }

    /// Number of components.
    pub fn len(&self) -> usize {
        self.cyclic.len()
    }

    /// The states of component `c`.
    #[inline]
    pub fn states(&self, c: usize) -> &[u32] {
        &self.states[self.start[c] as usize..self.start[c + 1] as usize]
    }

    /// Whether component `c` is cyclic (not a single state without self-loop).
    #[inline]
    pub fn is_cyclic(&self, c: usize) -> bool {
        self.cyclic[c]
    }

    /// The component of state `s`.
    #[inline]
    pub fn component_of(&self, s: usize) -> usize {
        self.component_of[s] as usize
    }

    /// The position of state `s` within its component.
    #[inline]
    pub fn local(&self, s: usize) -> usize {
        self.local[s] as usize
    }

    /// The number of states of the largest cyclic component (0 if there is none).
    pub fn largest_cyclic(&self) -> usize {
        self.largest_cyclic
    }
}

/// The levels of the components (in reverse topological order, so every edge enters an
/// earlier component) and the schedule they give (see [`Step`]).
fn schedule(
    model: &CompiledModel,
    states: &[u32],
    start: &[u32],
    component_of: &[u32],
    cyclic: &[bool],
) -> Vec<Step> {
    let rows = model.rows_ref();
    let mut level = vec![0u32; cyclic.len()];
    for c in 0..cyclic.len() {
        let mut l = 0;
        for &s in &states[start[c] as usize..start[c + 1] as usize] {
            let r = rows.rows(s as usize);
            let entries = rows.row_entries[r.start] as usize..rows.row_entries[r.end] as usize;
            for &t in &rows.succ[entries] {
                let d = component_of[t as usize] as usize;
                if d != c {
                    l = l.max(level[d] + 1);
                }
            }
        }
        level[c] = l;
    }
    let levels = level.iter().max().map_or(0, |&l| l as usize + 1);
    // cyclic components by level, then the trivial states by level in state order
    let mut by_level: Vec<Vec<Step>> = vec![Vec::new(); levels];
    for c in (0..cyclic.len()).filter(|&c| cyclic[c]) {
        by_level[level[c] as usize].push(Step::Cyclic(c as u32));
    }
    for (s, &c) in component_of.iter().enumerate() {
        let c = c as usize;
        if cyclic[c] {
            continue;
        }
        let steps = &mut by_level[level[c] as usize];
        match steps.last_mut() {
            Some(Step::Trivial { end, .. }) if *end as usize == s => *end += 1,
            _ => steps.push(Step::Trivial {
                first: s as u32,
                end: s as u32 + 1,
            }),
        }
    }
    by_level.into_iter().flatten().collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::models::random::{RandomModel, RandomModelSpec};
    use proptest::prelude::*;

    /// Reachability by breadth-first search over the compiled entries (independent of Tarjan).
    fn reachable(model: &CompiledModel, from: usize) -> Vec<bool> {
        let mut seen = vec![false; model.num_states()];
        let mut queue = vec![from];
        seen[from] = true;
        while let Some(s) = queue.pop() {
            for r in model.rows(s) {
                for k in model.entries(r) {
                    let t = model.successor(k);
                    if !seen[t] {
                        seen[t] = true;
                        queue.push(t);
                    }
                }
            }
        }
        seen
    }

    proptest! {
        #![proptest_config(ProptestConfig { cases: 48, ..ProptestConfig::default() })]

        /// Two states share a component iff each reaches the other; every edge goes to the
        /// same or an earlier component; cyclic iff two states or more or a self-loop.
        #[test]
        fn components_are_mutual_reachability_in_order(
            states in 2usize..60,
            successors in 1usize..3,
            seed in any::<u64>(),
        ) {
            let random = RandomModel::new(RandomModelSpec {
                states, actions_per_state: 2, actions: 3, successors_per_row: successors,
                terminal_states: 1, discount: 0.9, distance_weight: 0.3, seed,
            });
            let model = CompiledModel::new(&random).unwrap();
            let comps = Components::new(&model);
            let reach: Vec<Vec<bool>> = (0..states).map(|s| reachable(&model, s)).collect();
            let mut seen = vec![false; states];
            for c in 0..comps.len() {
                for (i, &s) in comps.states(c).iter().enumerate() {
                    let s = s as usize;
                    prop_assert!(!seen[s]);
                    seen[s] = true;
                    prop_assert_eq!(comps.component_of(s), c);
                    prop_assert_eq!(comps.local(s), i);
                }
                let size = comps.states(c).len();
                let s = comps.states(c)[0] as usize;
                let self_loop = model.rows(s).any(|r| model.entries(r).any(|k| model.successor(k) == s));
                prop_assert_eq!(comps.is_cyclic(c), size > 1 || self_loop);
            }
            prop_assert!(seen.iter().all(|&x| x));
            // the schedule lists every state once, and every edge enters an earlier step
            // (or, inside a cyclic component, the same one)
            let mut step_of = vec![usize::MAX; states];
            for (i, step) in comps.schedule().iter().enumerate() {
                let members: Vec<usize> = match *step {
                    Step::Trivial { first, end } => (first as usize..end as usize).collect(),
                    Step::Cyclic(c) => comps.states(c as usize).iter().map(|&s| s as usize).collect(),
                };
                for s in members {
                    prop_assert_eq!(step_of[s], usize::MAX);
                    prop_assert_eq!(comps.is_cyclic(comps.component_of(s)), matches!(step, Step::Cyclic(_)));
                    step_of[s] = i;
                }
            }
            for a in 0..states {
                for r in model.rows(a) {
                    for k in model.entries(r) {
                        let b = model.successor(k);
                        let inside = comps.is_cyclic(comps.component_of(a))
                            && comps.component_of(a) == comps.component_of(b);
                        prop_assert!(step_of[b] < step_of[a] || inside);
                    }
                }
            }
            for (a, from_a) in reach.iter().enumerate() {
                for (b, from_b) in reach.iter().enumerate() {
                    let same = comps.component_of(a) == comps.component_of(b);
                    prop_assert_eq!(same, from_a[b] && from_b[a]);
                }
                for r in model.rows(a) {
                    for k in model.entries(r) {
                        prop_assert!(comps.component_of(model.successor(k)) <= comps.component_of(a));
                    }
                }
            }
        }
    }

    proptest! {
        #![proptest_config(ProptestConfig { cases: 64, ..ProptestConfig::default() })]

        /// The shortcut never claims a giant component the decomposition does not have, and
        /// `Auto` decides as the decomposition alone would.
        #[test]
        fn giant_component_shortcut_agrees_with_the_decomposition(
            states in 2usize..80,
            successors in 1usize..4,
            terminal in 0usize..2,
            seed in any::<u64>(),
        ) {
            let random = RandomModel::new(RandomModelSpec {
                states, actions_per_state: 2, actions: 3, successors_per_row: successors,
                terminal_states: terminal, discount: 0.9, distance_weight: 0.3, seed,
            });
            let model = CompiledModel::new(&random).unwrap();
            let comps = Components::new(&model);
            let largest = comps.largest_cyclic();
            let giant = 2 * largest > states;
            if giant_component_of_first_state(&model) {
                prop_assert!(giant);
                prop_assert_eq!(comps.states(comps.component_of(0)).len(), largest);
            }
            prop_assert_eq!(model.has_giant_component(), giant);
            let fresh = CompiledModel::new(&random).unwrap();
            prop_assert_eq!(
                Decomposition::Auto.by_components(&fresh, LinearSolver::Auto),
                largest <= DENSE_BLOCK_MAX && 2 * largest <= states
            );
        }
    }

    /// On a random model with one giant component the shortcut decides (the decomposition is
    /// not computed), and it agrees with the decomposition.
    #[test]
    fn giant_component_of_a_random_model_is_found_without_the_decomposition() {
        let random = RandomModel::new(RandomModelSpec {
            states: 2_000,
            actions_per_state: 4,
            actions: 4,
            successors_per_row: 4,
            terminal_states: 1,
            discount: 0.95,
            distance_weight: 0.1,
            seed: 7,
        });
        let model = CompiledModel::new(&random).unwrap();
        assert!(giant_component_of_first_state(&model));
        assert!(!Decomposition::Auto.by_components(&model, LinearSolver::Auto));
        assert!(2 * Components::new(&model).largest_cyclic() > 2_000);
    }

    /// A chain of 200,000 states (a recursive search would overflow the stack).
    #[test]
    fn long_chain_needs_no_recursion() {
        use crate::model::params::{CostGradient, Parameters};
        use crate::model::ParaSdm;
        struct Chain(usize);
        impl ParaSdm for Chain {
            fn num_states(&self) -> usize {
                self.0
            }
            fn num_actions(&self) -> usize {
                1
            }
            fn discount(&self) -> f64 {
                1.0
            }
            fn is_terminal(&self, s: usize) -> bool {
                s + 1 == self.0
            }
            fn admissible_actions(&self, _: usize, out: &mut Vec<usize>) {
                out.push(0)
            }
            fn transitions(&self, s: usize, _: usize, _: &Parameters, out: &mut Vec<(usize, f64)>) {
                out.push((s + 1, 1.0))
            }
            fn cost(&self, _: usize, _: usize, _: usize, _: &Parameters) -> f64 {
                1.0
            }
            fn cost_gradient(
                &self,
                _: usize,
                _: usize,
                _: usize,
                _: &Parameters,
                _: &mut CostGradient,
            ) {
            }
        }
        let chain = Chain(200_000);
        let model = CompiledModel::new(&chain).unwrap();
        let comps = Components::new(&model);
        assert_eq!(comps.len(), 200_000);
        assert_eq!(comps.largest_cyclic(), 0);
        // sinks first: the terminal state is component 0
        assert_eq!(comps.states(0), &[199_999]);
        assert_eq!(comps.states(199_999), &[0]);
        // one level per state: the schedule runs the chain from its end
        assert_eq!(comps.schedule().len(), 200_000);
        assert_eq!(
            comps.schedule()[0],
            Step::Trivial {
                first: 199_999,
                end: 200_000
            }
        );
    }
}
