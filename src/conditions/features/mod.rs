//! The geometric reasoning engine: experience features generated procedurally from
//! any [`Scene`] (report §4.5.1).
//!
//! Start from [`FeatureSchema::new`] (the named features of a scene layout) and
//! [`FeatureMatrix::from_scenes`] (all features of many scenes, multi-core, with
//! constant and duplicated columns dropped and the name mapping kept).
//!
//! From the scene's elements the engine derives *views*: a point is itself; a circle
//! gives `<name> center` (a point) and `<name> edge` (the curve); a sphere gives
//! `<name> center` and `<name> surface`; a box gives `<name>` (the solid) and
//! `<name> center`; segments and planes are themselves; vectors take part in angles
//! only. Role labels add elements: a role carried by exactly one element is an alias
//! of it under the role's name; a role carried by several elements is a *group*
//! (`wall`), from which the engine derives `wall closest to <x>` and
//! `wall furthest from <x>` for every other element `x` (resolved per scenario, by
//! distance to `x`'s centre for round elements, to `x` itself otherwise).
//!
//! Features, in this order (so that de-duplication keeps the simplest name):
//! 1. observables (`ball radius`, with their units);
//! 2. `Radius(e)`, `Length(e)`, `Magnitude(e)` of circles/spheres, segments, vectors;
//! 3. `X(p)`, `Y(p)`, `Z(p)` of every point view;
//! 4. `Distance(a, b)` between every pair of views of different elements (not two
//!    members of one group), with the geometry of [`super::geometry::distance`];
//! 5. `AbsAngle(a, b)` (bearing from point `a` to point `b`, degrees from +x) and
//!    `Elevation(a, b)`; `AbsAngle(s)`, `Elevation(s)` of segments and vectors;
//!    `RelAngle(s, t)` (signed heading of `t` relative to `s`);
//! 6. binary comparisons `Distance(a, b) < Distance(c, d)` between pairs of
//!    distances that share an element ([`Comparisons::Anchored`], the default — this
//!    is where the tens of thousands come from) or between all pairs.
//!
//! Names are built from element names only, so every scenario with the same scene
//! layout yields the same names in the same order; a scene whose layout differs is
//! an error. Continuous features are `f32` columns; binary ones are bit-packed, 64
//! samples per word. Hidden experience features (report §4.5.2, learned from the
//! world model's time-invariant memory) are not generated here.
//!
//! The parts: `info` (options and feature descriptions), `views` (element slots
//! and the views derived from them), `schema` (one function per feature family,
//! and the per-scene computation), `layout` (bringing scenes with different
//! element sets to one layout) and `matrix` (the column-major matrix, with
//! de-duplication).

mod info;
mod layout;
mod matrix;
mod schema;
mod views;

pub use info::{Comparisons, FeatureConfig, FeatureInfo, FeatureKind};
pub use layout::normalise_layouts;
pub use matrix::{BitColumns, Column, FeatureMatrix};
pub use schema::FeatureSchema;

#[cfg(test)]
mod tests;
