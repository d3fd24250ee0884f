//! Parameters of a para-SDM: per-state blocks ζ_s ∈ ℝ^{dζ}, per-action blocks η_a ∈ ℝ^{dη} and
//! named environment blocks ξ_e owned by the model as a whole (a rain cell's centre, a
//! transmit power; docs/math.md §9), each of its own dimension.
//!
//! All components live in one flat vector θ = [ζ_0, …, ζ_{N-1}, η_0, …, η_{M-1}, ξ_0, …], so a
//! gradient ∂𝒱/∂θ, a velocity θ̇ and a finite-difference perturbation all share one shape.

use crate::error::{Error, Result};

/// How a parameter block evolves; `"role"` of a state or action in a model file.
#[derive(
    Debug,
    Clone,
    Copy,
    PartialEq,
    Eq,
    Hash,
    Default,
    serde::Serialize,
    serde::Deserialize,
    schemars::JsonSchema,
)]
#[serde(rename_all = "snake_case")]
pub enum Role {
    /// Constant: neither prescribed nor chosen.
    #[default]
    Fixed,
    /// Moves on its own: `ζ̇₁ = φ₁(ζ, η, t)` or `η̇₁ = ψ₁(ζ, η, t)`, given by the model (in a
    /// model file, by the block's `dynamics`).
    #[schemars(description = "Moves on its own along the block's `dynamics`.")]
    Prescribed,
    /// Chosen and steered by the engine (`ζ₂`, `η₂`); `parasdm solve` reports its gradient.
    Manipulable,
}

/// Who owns a parameter block.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Owner {
    /// The block ζ_s of state `s`.
    State(usize),
    /// The block η_a of action `a`.
    Action(usize),
    /// The environment block ξ_e, the `e`-th added by
    /// [`Parameters::add_environment`].
    Environment(usize),
}

/// A named environment block of a [`Parameters`] layout.
#[derive(Debug, Clone, PartialEq)]
struct EnvironmentBlock {
    name: String,
    role: Role,
    offset: usize,
    dim: usize,
}

/// The values and roles of all parameters of a model.
///
/// ```
/// use parasdm::{Parameters, Role};
/// // three states with 2-d positions, no action parameters
/// let mut p = Parameters::new(3, 2, 0, 0);
/// p.zeta_mut(1).copy_from_slice(&[1.0, 2.0]);
/// p.set_state_role(1, Role::Manipulable);
/// assert_eq!(p.zeta(1), &[1.0, 2.0]);
/// assert_eq!(p.len(), 6);
/// assert_eq!(p.components_with(Role::Manipulable), vec![2, 3]);
/// ```
#[derive(Debug, Clone, PartialEq)]
pub struct Parameters {
    num_states: usize,
    state_dim: usize,
    num_actions: usize,
    action_dim: usize,
    values: Vec<f64>,
    state_roles: Vec<Role>,
    action_roles: Vec<Role>,
    environment: Vec<EnvironmentBlock>,
}

impl Parameters {
    /// Parameters for `num_states` states with blocks of `state_dim` and `num_actions` actions
    /// with blocks of `action_dim`, all zero and [`Role::Fixed`].
    pub fn new(num_states: usize, state_dim: usize, num_actions: usize, action_dim: usize) -> Self {
        Self {
            num_states,
            state_dim,
            num_actions,
            action_dim,
            values: vec![0.0; num_states * state_dim + num_actions * action_dim],
            state_roles: vec![Role::Fixed; num_states],
            action_roles: vec![Role::Fixed; num_actions],
            environment: Vec::new(),
        }
    }

    /// No parameters at all (a plain MDP).
    pub fn none(num_states: usize, num_actions: usize) -> Self {
        Self::new(num_states, 0, num_actions, 0)
    }

    /// Number of states the layout is for.
    pub fn num_states(&self) -> usize {
        self.num_states
    }

    /// Number of actions the layout is for.
    pub fn num_actions(&self) -> usize {
        self.num_actions
    }

    /// Dimension dζ of each state block.
    pub fn state_dim(&self) -> usize {
        self.state_dim
    }

    /// Dimension dη of each action block.
    pub fn action_dim(&self) -> usize {
        self.action_dim
    }

    /// Total number of components.
    pub fn len(&self) -> usize {
        self.values.len()
    }

    /// Whether there are no components.
    pub fn is_empty(&self) -> bool {
        self.values.is_empty()
    }

    /// The flat vector θ.
    pub fn as_slice(&self) -> &[f64] {
        &self.values
    }

    /// The flat vector θ, mutable.
    pub fn as_mut_slice(&mut self) -> &mut [f64] {
        &mut self.values
    }

    /// Offset of state `s`'s block in θ.
    pub fn zeta_offset(&self, s: usize) -> usize {
        s * self.state_dim
    }

    /// Offset of action `a`'s block in θ.
    pub fn eta_offset(&self, a: usize) -> usize {
        self.num_states * self.state_dim + a * self.action_dim
    }

    /// ζ_s.
    pub fn zeta(&self, s: usize) -> &[f64] {
        let o = self.zeta_offset(s);
        &self.values[o..o + self.state_dim]
    }

    /// ζ_s, mutable.
    pub fn zeta_mut(&mut self, s: usize) -> &mut [f64] {
        let o = self.zeta_offset(s);
        &mut self.values[o..o + self.state_dim]
    }

    /// η_a.
    pub fn eta(&self, a: usize) -> &[f64] {
        let o = self.eta_offset(a);
        &self.values[o..o + self.action_dim]
    }

    /// η_a, mutable.
    pub fn eta_mut(&mut self, a: usize) -> &mut [f64] {
        let o = self.eta_offset(a);
        &mut self.values[o..o + self.action_dim]
    }

    /// Role of state `s`'s block.
    pub fn state_role(&self, s: usize) -> Role {
        self.state_roles[s]
    }

    /// Role of action `a`'s block.
    pub fn action_role(&self, a: usize) -> Role {
        self.action_roles[a]
    }

    /// Sets the role of state `s`'s block.
    pub fn set_state_role(&mut self, s: usize, role: Role) {
        self.state_roles[s] = role;
    }

    /// Sets the role of action `a`'s block.
    pub fn set_action_role(&mut self, a: usize, role: Role) {
        self.action_roles[a] = role;
    }

    /// Appends an environment block ξ called `name` with initial `values` and `role` at the
    /// end of θ and returns its index `e` ([`Owner::Environment`]`(e)`). Names must be
    /// non-empty and unique.
    ///
    /// ```
    /// use parasdm::{Owner, Parameters, Role};
    /// let mut p = Parameters::new(2, 2, 1, 0);
    /// let rain = p.add_environment("rain centre", &[0.5, 0.5], Role::Prescribed)?;
    /// assert_eq!(p.environment(rain), &[0.5, 0.5]);
    /// assert_eq!(p.environment_index("rain centre"), Some(rain));
    /// assert_eq!(p.block_range(Owner::Environment(rain)), Some(4..6));
    /// assert_eq!(p.components_with(Role::Prescribed), vec![4, 5]);
    /// # Ok::<(), parasdm::Error>(())
    /// ```
    pub fn add_environment(&mut self, name: &str, values: &[f64], role: Role) -> Result<usize> {
        if name.is_empty() || self.environment_index(name).is_some() {
            return Err(Error::InvalidArgument {
                name: "environment block",
                reason: format!("the name {name:?} is empty or already taken"),
            });
        }
        self.environment.push(EnvironmentBlock {
            name: name.to_owned(),
            role,
            offset: self.values.len(),
            dim: values.len(),
        });
        self.values.extend_from_slice(values);
        Ok(self.environment.len() - 1)
    }

    /// Number of environment blocks.
    pub fn num_environment(&self) -> usize {
        self.environment.len()
    }

    /// Index of the environment block called `name`.
    pub fn environment_index(&self, name: &str) -> Option<usize> {
        self.environment.iter().position(|b| b.name == name)
    }

    /// Name of environment block `e`.
    pub fn environment_name(&self, e: usize) -> &str {
        &self.environment[e].name
    }

    /// Offset of environment block `e` in θ.
    pub fn environment_offset(&self, e: usize) -> usize {
        self.environment[e].offset
    }

    /// ξ_e.
    pub fn environment(&self, e: usize) -> &[f64] {
        let b = &self.environment[e];
        &self.values[b.offset..b.offset + b.dim]
    }

    /// ξ_e, mutable.
    pub fn environment_mut(&mut self, e: usize) -> &mut [f64] {
        let b = &self.environment[e];
        &mut self.values[b.offset..b.offset + b.dim]
    }

    /// Role of environment block `e`.
    pub fn environment_role(&self, e: usize) -> Role {
        self.environment[e].role
    }

    /// Sets the role of environment block `e`.
    pub fn set_environment_role(&mut self, e: usize, role: Role) {
        self.environment[e].role = role;
    }

    /// Role of `owner`'s block, or `None` if the owner is out of range.
    pub fn role(&self, owner: Owner) -> Option<Role> {
        match owner {
            Owner::State(s) => self.state_roles.get(s).copied(),
            Owner::Action(a) => self.action_roles.get(a).copied(),
            Owner::Environment(e) => self.environment.get(e).map(|b| b.role),
        }
    }

    /// The owner and role of every block that has at least one component, in θ order.
    pub fn blocks(&self) -> impl Iterator<Item = (Owner, Role, std::ops::Range<usize>)> + '_ {
        let states = (0..self.num_states)
            .filter(|_| self.state_dim > 0)
            .map(|s| {
                let o = self.zeta_offset(s);
                (Owner::State(s), self.state_roles[s], o..o + self.state_dim)
            });
        let actions = (0..self.num_actions)
            .filter(|_| self.action_dim > 0)
            .map(|a| {
                let o = self.eta_offset(a);
                (
                    Owner::Action(a),
                    self.action_roles[a],
                    o..o + self.action_dim,
                )
            });
        let environment = self
            .environment
            .iter()
            .enumerate()
            .filter(|(_, b)| b.dim > 0)
            .map(|(e, b)| (Owner::Environment(e), b.role, b.offset..b.offset + b.dim));
        states.chain(actions).chain(environment)
    }

    /// The components of `owner`'s block in θ, or `None` if the owner is out of range.
    pub fn block_range(&self, owner: Owner) -> Option<std::ops::Range<usize>> {
        let (offset, dim) = match owner {
            Owner::State(s) if s < self.num_states => (self.zeta_offset(s), self.state_dim),
            Owner::Action(a) if a < self.num_actions => (self.eta_offset(a), self.action_dim),
            Owner::Environment(e) if e < self.environment.len() => {
                (self.environment[e].offset, self.environment[e].dim)
            }
            _ => return None,
        };
        Some(offset..offset + dim)
    }

    /// Indices in θ of every component whose block has `role`.
    pub fn components_with(&self, role: Role) -> Vec<usize> {
        self.blocks()
            .filter(|(_, r, _)| *r == role)
            .flat_map(|(_, _, range)| range)
            .collect()
    }

    /// Number of components whose block has `role`.
    pub fn count_with(&self, role: Role) -> usize {
        self.blocks()
            .filter(|(_, r, _)| *r == role)
            .map(|(_, _, range)| range.len())
            .sum()
    }

    /// Checks that `other` has the same layout (sizes and roles) as `self`.
    pub fn check_same_layout(&self, other: &Parameters) -> Result<()> {
        let same = self.num_states == other.num_states
            && self.state_dim == other.state_dim
            && self.num_actions == other.num_actions
            && self.action_dim == other.action_dim
            && self.environment.len() == other.environment.len()
            && self
                .environment
                .iter()
                .zip(&other.environment)
                .all(|(a, b)| a.dim == b.dim);
        if !same {
            return Err(Error::ParameterMismatch {
                reason: format!(
                    "expected {} states × {}, {} actions × {} and environment blocks of \
                     {:?}, got {} × {}, {} × {} and {:?}",
                    self.num_states,
                    self.state_dim,
                    self.num_actions,
                    self.action_dim,
                    self.environment_dims(),
                    other.num_states,
                    other.state_dim,
                    other.num_actions,
                    other.action_dim,
                    other.environment_dims()
                ),
            });
        }
        if let Some(i) = other.values.iter().position(|v| !v.is_finite()) {
            return Err(Error::ParameterMismatch {
                reason: format!("component {i} is not finite ({})", other.values[i]),
            });
        }
        Ok(())
    }

    fn environment_dims(&self) -> Vec<usize> {
        self.environment.iter().map(|b| b.dim).collect()
    }

    /// The values a row's transitions most likely depend on, for error messages: ζ_s, η_a
    /// and every environment block, by name.
    pub(crate) fn describe_for_row(&self, s: usize, a: usize) -> String {
        let mut parts = Vec::new();
        if self.state_dim > 0 && s < self.num_states {
            parts.push(format!("ζ_{s} = {:?}", self.zeta(s)));
        }
        if self.action_dim > 0 && a < self.num_actions {
            parts.push(format!("η_{a} = {:?}", self.eta(a)));
        }
        for (e, b) in self.environment.iter().enumerate() {
            parts.push(format!("{} = {:?}", b.name, self.environment(e)));
        }
        if parts.is_empty() {
            "no parameters".into()
        } else {
            parts.join(", ")
        }
    }
}

/// Where a model's [`cost_gradient`](crate::ParaSdm::cost_gradient) puts `∂c/∂θ` (and its
/// [`cost_hessian_vector`](crate::ParaSdm::cost_hessian_vector) puts `(∂²c/∂θ²) d`).
///
/// The engine hands one of these to the model with a weight `w` already set; the model calls
/// [`add_zeta`](Self::add_zeta) / [`add_eta`](Self::add_eta) once per block its cost touches,
/// and the sink adds `w · ∂c/∂(block)` to whatever the engine is accumulating (a full gradient
/// or a directional derivative), so a cost touching two blocks costs one call.
#[derive(Debug)]
pub struct CostGradient<'a> {
    weight: f64,
    target: Target<'a>,
    layout: &'a Parameters,
    fault: Option<String>,
}

#[derive(Debug)]
enum Target<'a> {
    /// `grad[θ] += w ∂c/∂θ`.
    Accumulate(&'a mut [f64]),
    /// `acc += w ∂c/∂θ · dθ`.
    Directional { direction: &'a [f64], acc: f64 },
    /// Pushes `(θ, w ∂c/∂θ)` for every component a block touches.
    Record(&'a mut Vec<(usize, f64)>),
}

impl<'a> CostGradient<'a> {
    /// A sink adding `weight · ∂c/∂θ` into `grad` (laid out like `layout`).
    pub(crate) fn accumulate(layout: &'a Parameters, grad: &'a mut [f64]) -> Self {
        debug_assert_eq!(grad.len(), layout.len());
        Self {
            weight: 1.0,
            target: Target::Accumulate(grad),
            layout,
            fault: None,
        }
    }

    /// A sink accumulating the directional derivative `Σ_θ weight · ∂c/∂θ · direction[θ]`.
    pub(crate) fn directional(layout: &'a Parameters, direction: &'a [f64]) -> Self {
        debug_assert_eq!(direction.len(), layout.len());
        Self {
            weight: 1.0,
            target: Target::Directional {
                direction,
                acc: 0.0,
            },
            layout,
            fault: None,
        }
    }

    /// A sink pushing `(θ, weight · ∂c/∂θ)` onto `pairs` for every component added (repeats
    /// included, in the order the model adds them).
    pub(crate) fn record(layout: &'a Parameters, pairs: &'a mut Vec<(usize, f64)>) -> Self {
        Self {
            weight: 1.0,
            target: Target::Record(pairs),
            layout,
            fault: None,
        }
    }

    /// The pairs recorded so far (a recording sink only).
    pub(crate) fn recorded(&mut self) -> Option<&mut Vec<(usize, f64)>> {
        match &mut self.target {
            Target::Record(pairs) => Some(pairs),
            _ => None,
        }
    }

    pub(crate) fn set_weight(&mut self, weight: f64) {
        self.weight = weight;
    }

    /// The weight every added derivative is multiplied by.
    pub(crate) fn weight(&self) -> f64 {
        self.weight
    }

    /// Takes the directional sum accumulated so far and resets it.
    pub(crate) fn take_directional(&mut self) -> f64 {
        match &mut self.target {
            Target::Directional { acc, .. } => std::mem::take(acc),
            Target::Accumulate(_) | Target::Record(_) => 0.0,
        }
    }

    /// Calls `f(θ, value)` for every non-zero accumulated component and zeroes it.
    pub(crate) fn drain_into(&mut self, mut f: impl FnMut(usize, f64)) {
        if let Target::Accumulate(grad) = &mut self.target {
            for (theta, g) in grad.iter_mut().enumerate() {
                if *g != 0.0 {
                    f(theta, std::mem::take(g));
                }
            }
        }
    }

    /// Takes the first fault (bad length or non-finite value) the model produced, if any.
    pub(crate) fn take_fault(&mut self) -> Option<String> {
        self.fault.take()
    }

    /// Adds `∂c/∂ζ_s = g` (length dζ).
    pub fn add_zeta(&mut self, s: usize, g: &[f64]) {
        if let Some((offset, dim)) = self.block(Owner::State(s), "add_zeta") {
            self.add(offset, dim, g);
        }
    }

    /// Adds `∂c/∂θ_owner = g` to `owner`'s block (a ζ or an η block, of its length).
    pub fn add_block(&mut self, owner: Owner, g: &[f64]) {
        if let Some((offset, dim)) = self.block(owner, "add_block") {
            self.add(offset, dim, g);
        }
    }

    /// Adds `∂c/∂ξ_e = g` to environment block `e` (of its length).
    pub fn add_environment(&mut self, e: usize, g: &[f64]) {
        if let Some((offset, dim)) = self.block(Owner::Environment(e), "add_environment") {
            self.add(offset, dim, g);
        }
    }

    /// Adds `∂c/∂η_a = g` (length dη).
    pub fn add_eta(&mut self, a: usize, g: &[f64]) {
        if let Some((offset, dim)) = self.block(Owner::Action(a), "add_eta") {
            self.add(offset, dim, g);
        }
    }

    /// Adds the gradient of `weight · ‖x − y‖²`, `x` the block of `a` and `y`
    /// that of `b`: `2 weight (x − y)` to `a`'s block and `−2 weight (x − y)` to `b`'s.
    ///
    /// ```
    /// use parasdm::model::geometry::squared_distance;
    /// use parasdm::{CostGradient, Owner, ParaSdm, Parameters, Role};
    /// // one state at x, moving to the terminal state at y: c = ‖x − y‖²
    /// struct Hop;
    /// impl ParaSdm for Hop {
    ///     fn num_states(&self) -> usize { 2 }
    ///     fn num_actions(&self) -> usize { 1 }
    ///     fn discount(&self) -> f64 { 1.0 }
    ///     fn is_terminal(&self, s: usize) -> bool { s == 1 }
    ///     fn admissible_actions(&self, _s: usize, out: &mut Vec<usize>) { out.push(0) }
    ///     fn transitions(&self, _s: usize, _a: usize, _p: &Parameters, out: &mut Vec<(usize, f64)>) {
    ///         out.push((1, 1.0))
    ///     }
    ///     fn parameters(&self) -> Parameters {
    ///         let mut p = Parameters::new(2, 2, 1, 0);
    ///         p.zeta_mut(0).copy_from_slice(&[3.0, 4.0]);
    ///         p.set_state_role(0, Role::Manipulable);
    ///         p
    ///     }
    ///     fn cost(&self, s: usize, _a: usize, next: usize, p: &Parameters) -> f64 {
    ///         squared_distance(p.zeta(s), p.zeta(next))
    ///     }
    ///     fn cost_gradient(&self, s: usize, _a: usize, next: usize, p: &Parameters, g: &mut CostGradient) {
    ///         g.add_squared_distance(Owner::State(s), p.zeta(s), Owner::State(next), p.zeta(next), 1.0);
    ///     }
    /// }
    /// let mut solver = parasdm::SoftSolver::new(&Hop, 1.0, Default::default())?; // β = 1
    /// let solution = solver.solve()?;
    /// assert!((solution.fixed_point.values[0] - 25.0).abs() < 1e-9);
    /// # Ok::<(), parasdm::Error>(())
    /// ```
    pub fn add_squared_distance(&mut self, a: Owner, x: &[f64], b: Owner, y: &[f64], weight: f64) {
        let scale = 2.0 * weight;
        let context = "add_squared_distance";
        let Some((a_offset, a_dim)) = self.block(a, context) else {
            return;
        };
        let Some((b_offset, b_dim)) = self.block(b, context) else {
            return;
        };
        if x.len() != a_dim || y.len() != b_dim || a_dim != b_dim {
            self.note_fault(format!(
                "squared distance between blocks of lengths {} and {} (expected {a_dim} and {b_dim})",
                x.len(),
                y.len()
            ));
            return;
        }
        let g = |i: usize| scale * (x[i] - y[i]);
        self.add_with(a_offset, a_dim, g);
        self.add_with(b_offset, b_dim, |i| -g(i));
    }

    /// Offset and length of `owner`'s block, or `None` (and a fault naming `context`) when it
    /// is out of range.
    fn block(&mut self, owner: Owner, context: &str) -> Option<(usize, usize)> {
        match self.layout.block_range(owner) {
            Some(range) => Some((range.start, range.len())),
            None => {
                self.note_fault(format!("{owner:?} out of range in {context}"));
                None
            }
        }
    }

    fn note_fault(&mut self, reason: String) {
        if self.fault.is_none() {
            self.fault = Some(reason);
        }
    }

    /// Adds the curvature of one squared-distance term `c = w ‖θ_A - θ_B‖²` along
    /// `direction` (laid out like θ):
    ///
    /// $$\Big(\frac{\partial^2 c}{\partial\theta^2}\, d\Big)_A = 2w\,(d_A - d_B), \qquad
    ///   \Big(\frac{\partial^2 c}{\partial\theta^2}\, d\Big)_B = -2w\,(d_A - d_B).$$
    ///
    /// The two blocks must have the same dimension. Meant for
    /// [`ParaSdm::cost_hessian_vector`](crate::ParaSdm::cost_hessian_vector):
    ///
    /// ```
    /// # use parasdm::{CostGradient, Owner, ParaSdm, Parameters};
    /// # struct Hop;
    /// # impl ParaSdm for Hop {
    /// #     fn num_states(&self) -> usize { 2 }
    /// #     fn num_actions(&self) -> usize { 1 }
    /// #     fn discount(&self) -> f64 { 1.0 }
    /// #     fn is_terminal(&self, s: usize) -> bool { s == 1 }
    /// #     fn admissible_actions(&self, _s: usize, out: &mut Vec<usize>) { out.push(0) }
    /// #     fn transitions(&self, _s: usize, _a: usize, _p: &Parameters, out: &mut Vec<(usize, f64)>) { out.push((1, 1.0)) }
    /// #     fn cost(&self, s: usize, _a: usize, next: usize, p: &Parameters) -> f64 { (p.zeta(s)[0] - p.zeta(next)[0]).powi(2) }
    /// #     fn cost_gradient(&self, s: usize, _a: usize, next: usize, p: &Parameters, g: &mut CostGradient) {
    /// #         let d = 2.0 * (p.zeta(s)[0] - p.zeta(next)[0]);
    /// #         g.add_zeta(s, &[d]);
    /// #         g.add_zeta(next, &[-d]);
    /// #     }
    /// // c(s, a, s') = ‖ζ_s - ζ_s'‖²
    /// fn cost_hessian_vector(
    ///     &self, s: usize, _a: usize, next: usize, _p: &Parameters, d: &[f64], out: &mut CostGradient,
    /// ) -> bool {
    ///     out.add_squared_distance_curvature(Owner::State(s), Owner::State(next), 1.0, d);
    ///     true
    /// }
    /// # }
    /// ```
    pub fn add_squared_distance_curvature(
        &mut self,
        first: Owner,
        second: Owner,
        weight: f64,
        direction: &[f64],
    ) {
        let context = "add_squared_distance_curvature";
        let Some((a, a_dim)) = self.block(first, context) else {
            return;
        };
        let Some((b, b_dim)) = self.block(second, context) else {
            return;
        };
        if a_dim != b_dim || direction.len() != self.layout.len() {
            self.note_fault(format!(
                "squared-distance term between {first:?} and {second:?}: blocks of {a_dim} and \
                 {b_dim} components, direction of {} (θ has {})",
                direction.len(),
                self.layout.len()
            ));
            return;
        }
        let (da, db) = (&direction[a..a + a_dim], &direction[b..b + b_dim]);
        let slope = |i: usize| 2.0 * weight * (da[i] - db[i]);
        self.add_with(a, a_dim, slope);
        self.add_with(b, b_dim, |i| -slope(i));
    }

    fn add(&mut self, offset: usize, dim: usize, g: &[f64]) {
        if g.len() != dim {
            self.note_fault(format!(
                "block gradient has length {}, expected {dim}",
                g.len()
            ));
            return;
        }
        self.add_with(offset, dim, |i| g[i]);
    }

    /// Adds `weight · g(i)` to component `offset + i` of the target, `i < dim`, unless some
    /// `g(i)` is not finite (a fault).
    fn add_with(&mut self, offset: usize, dim: usize, g: impl Fn(usize) -> f64) {
        if let Some(v) = (0..dim).map(&g).find(|v| !v.is_finite()) {
            self.note_fault(format!("non-finite gradient component {v}"));
            return;
        }
        let w = self.weight;
        match &mut self.target {
            Target::Accumulate(grad) => {
                for (i, dst) in grad[offset..offset + dim].iter_mut().enumerate() {
                    *dst += w * g(i);
                }
            }
            Target::Directional { direction, acc } => {
                let dot: f64 = direction[offset..offset + dim]
                    .iter()
                    .enumerate()
                    .map(|(i, d)| d * g(i))
                    .sum();
                *acc += w * dot;
            }
            Target::Record(pairs) => {
                pairs.extend((0..dim).map(|i| (offset + i, w * g(i))));
            }
        }
    }
}
