//! Scene layouts: whether scenes share one ([`same_layouts`]), and bringing scenes
//! with different element sets to one ([`normalise_layouts`]).

use super::super::geometry as g;
use super::views::{kind_tag, reference_geom};
use crate::app::{Geom, Scene};

/// The (name, kind) pairs of a scene's elements, then its observables' names.
fn layout_key(s: &Scene) -> impl Iterator<Item = (&str, &'static str)> + '_ {
    s.elements
        .iter()
        .map(|e| (e.name.as_str(), kind_tag(&e.geom)))
        .chain(
            s.observables
                .iter()
                .map(|o| (o.name.as_str(), "observable")),
        )
}

/// Whether every scene has the first one's elements (names, kinds) and observables.
pub(super) fn same_layouts(scenes: &[Scene]) -> bool {
    let Some(first) = scenes.first() else {
        return true;
    };
    scenes.iter().all(|s| {
        s.elements.len() == first.elements.len()
            && s.observables.len() == first.observables.len()
            && layout_key(s).eq(layout_key(first))
    })
}

/// The same kind of geometry with every number NaN (a role with no member in a scene).
fn nan_like(geom: &Geom) -> Geom {
    let n = [f64::NAN; 3];
    match geom {
        Geom::Point { .. } => Geom::Point { p: n },
        Geom::Segment { .. } => Geom::Segment { a: n, b: n },
        Geom::Circle { .. } => Geom::Circle {
            center: n,
            radius: f64::NAN,
        },
        Geom::Box { .. } => Geom::Box {
            center: n,
            half: n,
            yaw: f64::NAN,
        },
        Geom::Vector { .. } => Geom::Vector { origin: n, v: n },
        Geom::Plane { .. } => Geom::Plane {
            point: n,
            normal: n,
        },
        Geom::Sphere { .. } => Geom::Sphere {
            center: n,
            radius: f64::NAN,
        },
    }
}

/// Brings scenes with different element sets (a varying number of buildings …) to
/// one layout, so that every feature means the same in every scene:
///
/// - elements present in every scene (same name and kind) are kept, in the first
///   scene's order, with their roles; so are observables present in every scene;
/// - an element missing from some scenes is reached only through its roles: for
///   each such role `R` (members of the kind it first appears with) and each kept
///   non-vector element `E` not carrying `R`, the scene gets the elements
///   `R closest to E` and `R furthest from E` (just `R` when no scene has more than
///   one member) — the report's "labelled by role" elements. A scene without a
///   member of `R` gets NaN geometry there (its distances are missing values,
///   which trees send right, and its comparisons are false).
pub fn normalise_layouts(scenes: &[Scene]) -> Vec<Scene> {
    let Some(first) = scenes.first() else {
        return Vec::new();
    };
    let mut common: Vec<(String, &'static str)> = first
        .elements
        .iter()
        .map(|e| (e.name.clone(), kind_tag(&e.geom)))
        .collect();
    let mut obs: Vec<String> = first.observables.iter().map(|o| o.name.clone()).collect();
    for s in &scenes[1..] {
        common.retain(|(n, k)| {
            s.elements
                .iter()
                .any(|e| &e.name == n && kind_tag(&e.geom) == *k)
        });
        obs.retain(|n| s.observables.iter().any(|o| &o.name == n));
    }
    let is_common = |e: &crate::app::Element| {
        common
            .iter()
            .any(|(n, k)| *n == e.name && *k == kind_tag(&e.geom))
    };
    // Roles carried by variable elements, with the kind of their first member and
    // the most members any scene has.
    let mut roles: Vec<(String, Geom, usize)> = Vec::new();
    for s in scenes {
        for e in s.elements.iter().filter(|e| !is_common(e)) {
            for r in &e.roles {
                if !roles.iter().any(|(n, _, _)| n == r) {
                    roles.push((r.clone(), nan_like(&e.geom), 0));
                }
            }
        }
    }
    for (r, template, most) in &mut roles {
        let k = kind_tag(template);
        *most = scenes
            .iter()
            .map(|s| {
                s.elements
                    .iter()
                    .filter(|e| kind_tag(&e.geom) == k && e.roles.iter().any(|x| x == r))
                    .count()
            })
            .max()
            .unwrap_or(0);
    }
    scenes
        .iter()
        .map(|s| {
            let mut elements: Vec<crate::app::Element> = common
                .iter()
                .filter_map(|(n, _)| s.elements.iter().find(|e| &e.name == n).cloned())
                .collect();
            let mut extra: Vec<crate::app::Element> = Vec::new();
            for (r, template, most) in &roles {
                let k = kind_tag(template);
                let members: Vec<&crate::app::Element> = s
                    .elements
                    .iter()
                    .filter(|e| kind_tag(&e.geom) == k && e.roles.iter().any(|x| x == r))
                    .collect();
                if *most <= 1 {
                    let geom = members.first().map_or(template.clone(), |m| m.geom.clone());
                    extra.push(crate::app::Element {
                        name: r.clone(),
                        roles: Vec::new(),
                        geom,
                    });
                    continue;
                }
                for reference in &elements {
                    if matches!(reference.geom, Geom::Vector { .. })
                        || reference.roles.iter().any(|x| x == r)
                    {
                        continue;
                    }
                    let rg = reference_geom(&reference.geom);
                    for closest in [true, false] {
                        let mut best: Option<(&crate::app::Element, f64)> = None;
                        for m in &members {
                            let Some(d) = g::distance(&m.geom, &rg).filter(|d| !d.is_nan()) else {
                                continue;
                            };
                            if best.is_none_or(|(_, b)| if closest { d < b } else { d > b }) {
                                best = Some((m, d));
                            }
                        }
                        let word = if closest {
                            "closest to"
                        } else {
                            "furthest from"
                        };
                        extra.push(crate::app::Element {
                            name: format!("{r} {word} {}", reference.name),
                            roles: Vec::new(),
                            geom: best.map_or(template.clone(), |(m, _)| m.geom.clone()),
                        });
                    }
                }
            }
            for e in extra {
                if !elements.iter().any(|x| x.name == e.name) {
                    elements.push(e);
                }
            }
            let observables = obs
                .iter()
                .filter_map(|n| s.observables.iter().find(|o| &o.name == n).cloned())
                .collect();
            crate::app::Scene {
                elements,
                observables,
            }
        })
        .collect()
}
