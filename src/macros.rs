//! Chainable setters for the settings structs.
//!
//! Every settings struct is `#[non_exhaustive]` (a new field is not a breaking change), so
//! other crates cannot write it as a struct literal: they start from `Default` and replace
//! fields with these setters, `SoftSettings::default().tolerance(1e-12).max_iterations(50)`.

/// `pub fn field(mut self, field: T) -> Self` for each listed field of `$ty`.
macro_rules! setters {
    ($ty:ty { $($field:ident: $t:ty),* $(,)? }) => {
        impl $ty {
            $(
                #[doc = concat!("These settings with `", stringify!($field), "` replaced.")]
                #[must_use]
                pub fn $field(mut self, $field: $t) -> Self {
                    self.$field = $field;
                    self
                }
            )*
        }
    };
}

pub(crate) use setters;
