//! [`FeatureSchema`]: the named features of one scene layout, generated one
//! feature family at a time (in the order of the module docs, so that
//! de-duplication keeps the simplest name), and how to compute them for any scene
//! with that layout.

use std::collections::{HashMap, HashSet};

use super::super::ConditionsError;
use super::super::geometry as g;
use super::info::{Comparisons, FeatureConfig, FeatureInfo, FeatureKind};
use super::views::{
    Slot, SlotSource, View, Views, has_nan, kind_tag, point_of, reference_geom, view_geom,
};
use crate::app::{Geom, Scene};

/// How one continuous feature is computed (indices into slots, views, distances).
#[derive(Clone, Copy, Debug)]
enum Cont {
    Observable(usize),
    Radius(usize),
    Length(usize),
    Magnitude(usize),
    Coord(usize, usize),
    Distance(usize),
    Bearing(usize, usize),
    Elevation(usize, usize),
    Heading(usize),
    Pitch(usize),
    RelAngle(usize, usize),
}

/// The continuous features generated so far: how to compute each, and its description.
#[derive(Default)]
struct Continuous {
    kinds: Vec<Cont>,
    info: Vec<FeatureInfo>,
}

impl Continuous {
    fn push(&mut self, c: Cont, name: String, unit: &str, kind: FeatureKind) {
        self.kinds.push(c);
        self.info.push(FeatureInfo::continuous(name, unit, kind));
    }
}

/// The named features of one scene layout, and how to compute them for any scene
/// with the same layout (element names and kinds, observable names).
#[derive(Clone, Debug)]
pub struct FeatureSchema {
    layout: Vec<(String, &'static str)>,
    observables: Vec<String>,
    slots: Vec<Slot>,
    views: Vec<View>,
    pub(super) distances: Vec<(usize, usize)>,
    continuous: Vec<Cont>,
    pub(super) comparisons: Vec<(u32, u32)>,
    pub(super) cont_info: Vec<FeatureInfo>,
    pub(super) bin_info: Vec<FeatureInfo>,
}

/// Element names must be non-empty and unique, observable names unique.
fn check_names(scene: &Scene) -> Result<(), ConditionsError> {
    let mut seen = HashSet::new();
    for (i, e) in scene.elements.iter().enumerate() {
        if e.name.trim().is_empty() {
            return Err(ConditionsError::field(
                format!("scene.elements[{i}].name"),
                "must not be empty",
            ));
        }
        if !seen.insert(e.name.as_str()) {
            return Err(ConditionsError::field(
                format!("scene.elements[{i}].name"),
                format!("duplicate element name `{}`", e.name),
            ));
        }
    }
    let mut obs_seen = HashSet::new();
    for (i, o) in scene.observables.iter().enumerate() {
        if !obs_seen.insert(o.name.as_str()) {
            return Err(ConditionsError::field(
                format!("scene.observables[{i}].name"),
                format!("duplicate observable name `{}`", o.name),
            ));
        }
    }
    Ok(())
}

/// Family 1: the scene's observables, with their units.
fn observable_features(scene: &Scene, out: &mut Continuous) {
    for (i, o) in scene.observables.iter().enumerate() {
        out.push(
            Cont::Observable(i),
            o.name.clone(),
            &o.unit,
            FeatureKind::Observable,
        );
    }
}

/// Family 2: `Radius`, `Length`, `Magnitude` of the base circles/spheres, segments
/// and vectors.
fn size_features(scene: &Scene, v: &Views, out: &mut Continuous) {
    for (si, s) in v.slots.iter().enumerate() {
        let SlotSource::Base(i) = s.source else {
            continue;
        };
        let name = &v.slot_names[si];
        match scene.elements[i].geom {
            Geom::Circle { .. } | Geom::Sphere { .. } => out.push(
                Cont::Radius(si),
                format!("Radius({name})"),
                "m",
                FeatureKind::Size,
            ),
            Geom::Segment { .. } => out.push(
                Cont::Length(si),
                format!("Length({name})"),
                "m",
                FeatureKind::Size,
            ),
            Geom::Vector { .. } => out.push(
                Cont::Magnitude(si),
                format!("Magnitude({name})"),
                "",
                FeatureKind::Size,
            ),
            _ => {}
        }
    }
}

/// Family 3: `X`, `Y`, `Z` of every point view.
fn coordinate_features(v: &Views, out: &mut Continuous) {
    for (vi, view) in v.views.iter().enumerate() {
        if view.point {
            for (axis, a) in ["X", "Y", "Z"].iter().enumerate() {
                out.push(
                    Cont::Coord(vi, axis),
                    format!("{a}({})", v.view_names[vi]),
                    "m",
                    FeatureKind::Coordinate,
                );
            }
        }
    }
}

/// Family 4: `Distance(a, b)` between every pair of views of different objects
/// (not two members of one group, not an alias and its element). Returns the view
/// pairs, in feature order.
fn distance_features(v: &Views, out: &mut Continuous) -> Vec<(usize, usize)> {
    let mut distances = Vec::new();
    for a in 0..v.views.len() {
        for b in a + 1..v.views.len() {
            let (sa, sb) = (v.views[a].slot, v.views[b].slot);
            if v.same_object(sa, sb) || v.same_group(sa, sb) || v.same_source(sa, sb) {
                continue;
            }
            let d = distances.len();
            distances.push((a, b));
            out.push(
                Cont::Distance(d),
                format!("Distance({}, {})", v.view_names[a], v.view_names[b]),
                "m",
                FeatureKind::Distance,
            );
        }
    }
    distances
}

/// Family 5: `AbsAngle(a, b)` and `Elevation(a, b)` between point views (pairs as
/// for distances); `AbsAngle(s)` and `Elevation(s)` of segments and vectors;
/// `RelAngle(s, t)` between those.
fn angle_features(scene: &Scene, v: &Views, out: &mut Continuous) {
    for a in 0..v.views.len() {
        for b in a + 1..v.views.len() {
            let (sa, sb) = (v.views[a].slot, v.views[b].slot);
            if !v.views[a].point
                || !v.views[b].point
                || v.same_object(sa, sb)
                || v.same_group(sa, sb)
                || v.same_source(sa, sb)
            {
                continue;
            }
            let (na, nb) = (&v.view_names[a], &v.view_names[b]);
            out.push(
                Cont::Bearing(a, b),
                format!("AbsAngle({na}, {nb})"),
                "deg",
                FeatureKind::Angle,
            );
            out.push(
                Cont::Elevation(a, b),
                format!("Elevation({na}, {nb})"),
                "deg",
                FeatureKind::Angle,
            );
        }
    }
    let directional: Vec<usize> = (0..v.slots.len())
        .filter(|&si| {
            matches!(
                v.template_geom(scene, si),
                Geom::Segment { .. } | Geom::Vector { .. }
            )
        })
        .collect();
    for &si in &directional {
        let n = &v.slot_names[si];
        out.push(
            Cont::Heading(si),
            format!("AbsAngle({n})"),
            "deg",
            FeatureKind::Angle,
        );
        out.push(
            Cont::Pitch(si),
            format!("Elevation({n})"),
            "deg",
            FeatureKind::Angle,
        );
    }
    for (k, &a) in directional.iter().enumerate() {
        for &b in &directional[k + 1..] {
            if v.same_group(a, b) || v.same_source(a, b) {
                continue;
            }
            out.push(
                Cont::RelAngle(a, b),
                format!("RelAngle({}, {})", v.slot_names[a], v.slot_names[b]),
                "deg",
                FeatureKind::Angle,
            );
        }
    }
}

/// Family 6: binary `Distance(a, b) < Distance(c, d)` between pairs of distances
/// (sharing an object, for [`Comparisons::Anchored`]): the pairs of distance
/// indices and their descriptions.
fn comparison_features(
    v: &Views,
    distances: &[(usize, usize)],
    mode: Comparisons,
) -> (Vec<(u32, u32)>, Vec<FeatureInfo>) {
    let mut comparisons = Vec::new();
    let mut bin_info = Vec::new();
    if mode == Comparisons::None {
        return (comparisons, bin_info);
    }
    let dist_names: Vec<String> = distances
        .iter()
        .map(|&(a, b)| format!("Distance({}, {})", v.view_names[a], v.view_names[b]))
        .collect();
    let obj = |view: usize| v.object_of_view(view);
    for i in 0..distances.len() {
        let (a1, b1) = (obj(distances[i].0), obj(distances[i].1));
        for j in i + 1..distances.len() {
            let (a2, b2) = (obj(distances[j].0), obj(distances[j].1));
            let shares = a1 == a2 || a1 == b2 || b1 == a2 || b1 == b2;
            if mode == Comparisons::Anchored && !shares {
                continue;
            }
            comparisons.push((i as u32, j as u32));
            bin_info.push(FeatureInfo::binary(
                format!("{} < {}", dist_names[i], dist_names[j]),
                Some(format!("{} >= {}", dist_names[i], dist_names[j])),
                FeatureKind::Comparison,
            ));
        }
    }
    (comparisons, bin_info)
}

impl FeatureSchema {
    /// Builds the schema of `scene`'s layout.
    pub fn new(scene: &Scene, cfg: &FeatureConfig) -> Result<Self, ConditionsError> {
        let layout: Vec<(String, &'static str)> = scene
            .elements
            .iter()
            .map(|e| (e.name.clone(), kind_tag(&e.geom)))
            .collect();
        check_names(scene)?;
        let v = Views::new(scene, cfg.role_groups)?;
        let mut cont = Continuous::default();
        observable_features(scene, &mut cont);
        size_features(scene, &v, &mut cont);
        if cfg.coordinates {
            coordinate_features(&v, &mut cont);
        }
        let distances = distance_features(&v, &mut cont);
        if cfg.angles {
            angle_features(scene, &v, &mut cont);
        }
        let (comparisons, bin_info) = comparison_features(&v, &distances, cfg.comparisons);
        let mut schema = Self {
            layout,
            observables: scene.observables.iter().map(|o| o.name.clone()).collect(),
            slots: v.slots,
            views: v.views,
            distances,
            continuous: cont.kinds,
            comparisons,
            cont_info: cont.info,
            bin_info,
        };
        schema.make_names_unique();
        Ok(schema)
    }

    fn make_names_unique(&mut self) {
        let mut count: HashMap<String, usize> = HashMap::new();
        for info in self.cont_info.iter_mut().chain(self.bin_info.iter_mut()) {
            let c = count.entry(info.name.clone()).or_insert(0);
            *c += 1;
            if *c > 1 {
                info.name = format!("{} #{}", info.name, c);
            }
        }
    }

    /// Names of all generated features (continuous first, then binary), before de-duplication.
    pub fn names(&self) -> Vec<&str> {
        self.cont_info
            .iter()
            .chain(&self.bin_info)
            .map(|f| f.name.as_str())
            .collect()
    }

    /// Number of continuous features generated.
    pub fn n_continuous(&self) -> usize {
        self.cont_info.len()
    }

    /// Number of binary features generated.
    pub fn n_binary(&self) -> usize {
        self.bin_info.len()
    }

    /// Checks that `scene` has this schema's layout.
    pub(super) fn check_layout(&self, scene: &Scene, index: usize) -> Result<(), ConditionsError> {
        let same = scene.elements.len() == self.layout.len()
            && scene
                .elements
                .iter()
                .zip(&self.layout)
                .all(|(e, (n, k))| &e.name == n && kind_tag(&e.geom) == *k)
            && scene.observables.len() == self.observables.len()
            && scene
                .observables
                .iter()
                .zip(&self.observables)
                .all(|(o, n)| &o.name == n);
        let roles_ok = self.slots.iter().all(|s| match &s.source {
            SlotSource::Role { role, first } => scene
                .elements
                .iter()
                .find(|e| e.roles.iter().any(|r| r == role))
                .is_some_and(|e| kind_tag(&e.geom) == self.layout[*first].1),
            _ => true,
        });
        if !roles_ok {
            return Err(ConditionsError::field(
                format!("scenes[{index}]"),
                "a role of the first scene is missing (or on an element of another kind)",
            ));
        }
        if same {
            Ok(())
        } else {
            Err(ConditionsError::field(
                format!("scenes[{index}]"),
                "scene layout (element names/kinds or observables) differs from the first scene",
            ))
        }
    }

    fn resolve(&self, scene: &Scene) -> Vec<usize> {
        let mut out = Vec::with_capacity(self.slots.len());
        for s in &self.slots {
            out.push(match &s.source {
                SlotSource::Base(i) => *i,
                SlotSource::Role { role, first } => scene
                    .elements
                    .iter()
                    .position(|e| e.roles.iter().any(|r| r == role))
                    .unwrap_or(*first),
                SlotSource::Ranked {
                    members,
                    reference,
                    closest,
                } => {
                    let rg = reference_geom(&scene.elements[*reference].geom);
                    let mut best = members[0];
                    let mut best_d = f64::NAN;
                    for &m in members {
                        let d = g::distance(&scene.elements[m].geom, &rg).unwrap_or(f64::NAN);
                        let better =
                            best_d.is_nan() || if *closest { d < best_d } else { d > best_d };
                        if better && !d.is_nan() {
                            best = m;
                            best_d = d;
                        }
                    }
                    best
                }
            });
        }
        out
    }

    /// Continuous values and distances of one scene (layout already checked).
    pub(super) fn compute(&self, scene: &Scene) -> (Vec<f32>, Vec<f64>) {
        let slot_elem = self.resolve(scene);
        let geom_of = |si: usize| &scene.elements[slot_elem[si]].geom;
        let view_geoms: Vec<Geom> = self
            .views
            .iter()
            .map(|v| view_geom(geom_of(v.slot), v.part))
            .collect();
        let dists: Vec<f64> = self
            .distances
            .iter()
            .map(|&(a, b)| {
                // A role without a member in this scene has NaN geometry: the distance
                // is missing (the primitives clamp with `max`, which would hide NaN).
                if has_nan(&view_geoms[a]) || has_nan(&view_geoms[b]) {
                    f64::NAN
                } else {
                    g::distance(&view_geoms[a], &view_geoms[b]).unwrap_or(f64::NAN)
                }
            })
            .collect();
        let dir = |si: usize| g::direction(geom_of(si)).unwrap_or([0.0; 3]);
        let vals = self
            .continuous
            .iter()
            .map(|c| {
                (match *c {
                    Cont::Observable(i) => scene.observables[i].value,
                    Cont::Radius(si) => match geom_of(si) {
                        Geom::Circle { radius, .. } | Geom::Sphere { radius, .. } => *radius,
                        _ => f64::NAN,
                    },
                    Cont::Length(si) | Cont::Magnitude(si) => g::length(dir(si)),
                    Cont::Coord(vi, axis) => point_of(&view_geoms[vi])[axis],
                    Cont::Distance(d) => dists[d],
                    Cont::Bearing(a, b) => {
                        g::bearing_deg(point_of(&view_geoms[a]), point_of(&view_geoms[b]))
                    }
                    Cont::Elevation(a, b) => {
                        let (pa, pb) = (point_of(&view_geoms[a]), point_of(&view_geoms[b]));
                        g::elevation_deg([pb[0] - pa[0], pb[1] - pa[1], pb[2] - pa[2]])
                    }
                    Cont::Heading(si) => g::heading_deg(dir(si)),
                    Cont::Pitch(si) => g::elevation_deg(dir(si)),
                    Cont::RelAngle(a, b) => g::relative_heading_deg(dir(a), dir(b)),
                }) as f32
            })
            .collect();
        (vals, dists)
    }

    /// All feature values of one scene as `f64` (binary ones 0/1), in [`Self::names`] order.
    pub fn values(&self, scene: &Scene) -> Result<Vec<f64>, ConditionsError> {
        self.check_layout(scene, 0)?;
        let (vals, d) = self.compute(scene);
        let mut out: Vec<f64> = vals.into_iter().map(f64::from).collect();
        out.extend(
            self.comparisons
                .iter()
                .map(|&(i, j)| f64::from(u8::from(d[i as usize] < d[j as usize]))),
        );
        Ok(out)
    }
}
