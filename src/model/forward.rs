//! [`forward_para_sdm!`](crate::forward_para_sdm): a model that wraps another one and
//! changes a few of its methods.

/// Writes every [`ParaSdm`](crate::ParaSdm) method of an `impl` block as a call of the same
/// method of the wrapped model `self.<field>`, except the methods named after `except`: the
/// block defines those itself, or leaves them to the trait's defaults (a wrapper that hides
/// what the wrapped model provides).
///
/// Every method of the trait is forwarded, the optional ones too (the transition gradients,
/// the squared-distance terms, the state weights, ...), so a wrapper keeps whatever the wrapped
/// model provides, also methods the trait gains later.
///
/// ```
/// use parasdm::models::clustering::Clustering;
/// use parasdm::ParaSdm;
///
/// /// `M` with the weight of state 0 tripled.
/// struct Heavier<M>(M);
///
/// impl<M: ParaSdm> ParaSdm for Heavier<M> {
///     parasdm::forward_para_sdm!(0, except state_weight);
///
///     fn state_weight(&self, s: usize) -> f64 {
///         if s == 0 { 3.0 * self.0.state_weight(s) } else { self.0.state_weight(s) }
///     }
/// }
///
/// let points = Clustering::new(&[[0.0, 0.0], [1.0, 0.0], [5.0, 1.0]], 2)?;
/// let heavier = Heavier(points.clone());
/// assert_eq!(heavier.state_weight(0), 3.0 * points.state_weight(0));
/// // the rest is the wrapped model's, the optional methods too
/// let (mut a, mut b) = (Vec::new(), Vec::new());
/// assert_eq!(heavier.squared_distance_terms(0, 1, 3, &mut a), points.squared_distance_terms(0, 1, 3, &mut b));
/// assert_eq!(a, b);
/// # Ok::<(), parasdm::Error>(())
/// ```
#[macro_export]
macro_rules! forward_para_sdm {
    ($field:tt) => {
        $crate::forward_para_sdm!($field, except);
    };
    ($field:tt, except $($skip:ident),* $(,)?) => {
        $crate::__forward_unless_listed!(num_states [$($skip)*]
            fn num_states(&self) -> usize {
                self.$field.num_states()
            });
        $crate::__forward_unless_listed!(num_actions [$($skip)*]
            fn num_actions(&self) -> usize {
                self.$field.num_actions()
            });
        $crate::__forward_unless_listed!(discount [$($skip)*]
            fn discount(&self) -> f64 {
                self.$field.discount()
            });
        $crate::__forward_unless_listed!(is_terminal [$($skip)*]
            fn is_terminal(&self, s: usize) -> bool {
                self.$field.is_terminal(s)
            });
        $crate::__forward_unless_listed!(admissible_actions [$($skip)*]
            fn admissible_actions(&self, s: usize, out: &mut ::std::vec::Vec<usize>) {
                self.$field.admissible_actions(s, out)
            });
        $crate::__forward_unless_listed!(transitions [$($skip)*]
            fn transitions(
                &self,
                s: usize,
                a: usize,
                params: &$crate::Parameters,
                out: &mut ::std::vec::Vec<(usize, f64)>,
            ) {
                self.$field.transitions(s, a, params, out)
            });
        $crate::__forward_unless_listed!(transitions_depend_on_parameters [$($skip)*]
            fn transitions_depend_on_parameters(&self, s: usize, a: usize) -> bool {
                self.$field.transitions_depend_on_parameters(s, a)
            });
        $crate::__forward_unless_listed!(transition_gradient [$($skip)*]
            fn transition_gradient(
                &self,
                s: usize,
                a: usize,
                next: usize,
                params: &$crate::Parameters,
                grad: &mut $crate::CostGradient,
            ) {
                self.$field.transition_gradient(s, a, next, params, grad)
            });
        $crate::__forward_unless_listed!(transition_gradient_row [$($skip)*]
            fn transition_gradient_row(
                &self,
                s: usize,
                a: usize,
                successors: &[usize],
                factors: &[f64],
                params: &$crate::Parameters,
                grad: &mut $crate::CostGradient,
            ) {
                self.$field
                    .transition_gradient_row(s, a, successors, factors, params, grad)
            });
        $crate::__forward_unless_listed!(transition_hessian_row [$($skip)*]
            fn transition_hessian_row(
                &self,
                s: usize,
                a: usize,
                successors: &[usize],
                factors: &[f64],
                params: &$crate::Parameters,
                direction: &[f64],
                grad: &mut $crate::CostGradient,
            ) -> bool {
                self.$field
                    .transition_hessian_row(s, a, successors, factors, params, direction, grad)
            });
        $crate::__forward_unless_listed!(parameters [$($skip)*]
            fn parameters(&self) -> $crate::Parameters {
                self.$field.parameters()
            });
        $crate::__forward_unless_listed!(cost [$($skip)*]
            fn cost(&self, s: usize, a: usize, next: usize, params: &$crate::Parameters) -> f64 {
                self.$field.cost(s, a, next, params)
            });
        $crate::__forward_unless_listed!(cost_gradient [$($skip)*]
            fn cost_gradient(
                &self,
                s: usize,
                a: usize,
                next: usize,
                params: &$crate::Parameters,
                grad: &mut $crate::CostGradient,
            ) {
                self.$field.cost_gradient(s, a, next, params, grad)
            });
        $crate::__forward_unless_listed!(cost_hessian_vector [$($skip)*]
            fn cost_hessian_vector(
                &self,
                s: usize,
                a: usize,
                next: usize,
                params: &$crate::Parameters,
                direction: &[f64],
                out: &mut $crate::CostGradient,
            ) -> bool {
                self.$field
                    .cost_hessian_vector(s, a, next, params, direction, out)
            });
        $crate::__forward_unless_listed!(prescribed_velocity [$($skip)*]
            fn prescribed_velocity(&self, params: &$crate::Parameters, t: f64, velocity: &mut [f64]) {
                self.$field.prescribed_velocity(params, t, velocity)
            });
        $crate::__forward_unless_listed!(squared_distance_terms [$($skip)*]
            fn squared_distance_terms(
                &self,
                s: usize,
                a: usize,
                next: usize,
                out: &mut ::std::vec::Vec<($crate::Owner, $crate::Owner, f64)>,
            ) -> bool {
                self.$field.squared_distance_terms(s, a, next, out)
            });
        $crate::__forward_unless_listed!(squared_distance_rest_is_constant [$($skip)*]
            fn squared_distance_rest_is_constant(&self) -> bool {
                self.$field.squared_distance_rest_is_constant()
            });
        $crate::__forward_unless_listed!(state_weight [$($skip)*]
            fn state_weight(&self, s: usize) -> f64 {
                self.$field.state_weight(s)
            });
    };
}

/// The method item after the list unless its name (first) is in the list. `macro_rules!`
/// cannot compare two identifiers it was given, so each method has an arm that matches its own
/// name at the head of the list.
#[doc(hidden)]
#[macro_export]
macro_rules! __forward_unless_listed {
    (num_states [num_states $($rest:ident)*] $($item:tt)*) => {};
    (num_actions [num_actions $($rest:ident)*] $($item:tt)*) => {};
    (discount [discount $($rest:ident)*] $($item:tt)*) => {};
    (is_terminal [is_terminal $($rest:ident)*] $($item:tt)*) => {};
    (admissible_actions [admissible_actions $($rest:ident)*] $($item:tt)*) => {};
    (transitions [transitions $($rest:ident)*] $($item:tt)*) => {};
    (transitions_depend_on_parameters [transitions_depend_on_parameters $($rest:ident)*] $($item:tt)*) => {};
    (transition_gradient [transition_gradient $($rest:ident)*] $($item:tt)*) => {};
    (transition_gradient_row [transition_gradient_row $($rest:ident)*] $($item:tt)*) => {};
    (transition_hessian_row [transition_hessian_row $($rest:ident)*] $($item:tt)*) => {};
    (parameters [parameters $($rest:ident)*] $($item:tt)*) => {};
    (cost [cost $($rest:ident)*] $($item:tt)*) => {};
    (cost_gradient [cost_gradient $($rest:ident)*] $($item:tt)*) => {};
    (cost_hessian_vector [cost_hessian_vector $($rest:ident)*] $($item:tt)*) => {};
    (prescribed_velocity [prescribed_velocity $($rest:ident)*] $($item:tt)*) => {};
    (squared_distance_terms [squared_distance_terms $($rest:ident)*] $($item:tt)*) => {};
    (squared_distance_rest_is_constant [squared_distance_rest_is_constant $($rest:ident)*] $($item:tt)*) => {};
    (state_weight [state_weight $($rest:ident)*] $($item:tt)*) => {};
    ($name:ident [] $($item:tt)*) => {
        $($item)*
    };
    ($name:ident [$other:ident $($rest:ident)*] $($item:tt)*) => {
        $crate::__forward_unless_listed!($name [$($rest)*] $($item)*);
    };
}

#[cfg(test)]
mod tests {
    /// The macro forwards every method the trait declares: each `fn` of `pub trait ParaSdm`
    /// in the source has its arm in `__forward_unless_listed!` and its call in
    /// `forward_para_sdm!`.
    #[test]
    fn every_trait_method_is_forwarded() {
        let trait_source = include_str!("mod.rs");
        let start = trait_source.find("pub trait ParaSdm {").expect("the trait");
        let end = start
            + trait_source[start..]
                .find("\n}\n")
                .expect("the trait's end");
        let methods: Vec<&str> = trait_source[start..end]
            .lines()
            .filter_map(|l| l.trim_start().strip_prefix("fn "))
            .map(|l| l.split(['(', '<']).next().unwrap_or_default())
            .collect();
        assert!(methods.len() >= 18, "{methods:?}");
        let macros: String = include_str!("forward.rs")
            .chars()
            .filter(|c| !c.is_whitespace())
            .collect();
        for m in methods {
            assert!(
                macros.contains(&format!("({m}[{m}$($rest:ident)*]$($item:tt)*)=>{{}};")),
                "`{m}` has no arm in __forward_unless_listed!"
            );
            assert!(
                macros.contains(&format!("fn{m}("))
                    && macros.contains(&format!("self.$field.{m}(")),
                "`{m}` is not forwarded by forward_para_sdm!"
            );
        }
    }
}
