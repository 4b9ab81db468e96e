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

use std::collections::HashMap;
use std::collections::hash_map::DefaultHasher;
use std::hash::{Hash, Hasher};

use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use super::ConditionsError;
use super::geometry as g;
use crate::app::{Geom, Scene};

/// Which distance comparisons become binary features.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum Comparisons {
    /// None.
    None,
    /// Pairs of distances that share an element (the default).
    #[default]
    Anchored,
    /// All pairs of distances (quadratic in the number of distances).
    All,
}

/// Options of the feature engine.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct FeatureConfig {
    /// Which distance comparisons to generate.
    pub comparisons: Comparisons,
    /// Generate angles (bearings, headings, relative angles).
    pub angles: bool,
    /// Generate coordinates of point views.
    pub coordinates: bool,
    /// Derive `closest to` / `furthest from` elements from role groups.
    pub role_groups: bool,
    /// Drop constant and exactly duplicated columns.
    pub dedup: bool,
}

impl Default for FeatureConfig {
    fn default() -> Self {
        Self {
            comparisons: Comparisons::Anchored,
            angles: true,
            coordinates: true,
            role_groups: true,
            dedup: true,
        }
    }
}

/// What a feature measures.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum FeatureKind {
    /// A non-geometric observable.
    Observable,
    /// A radius, length or magnitude.
    Size,
    /// A coordinate of a point.
    Coordinate,
    /// A distance between two views.
    Distance,
    /// An angle (bearing, heading, elevation, relative angle).
    Angle,
    /// A binary comparison between two distances.
    Comparison,
    /// A feature supplied directly as a column (synthetic data, benchmarks).
    Column,
    /// A hidden experience feature learned from the trajectories (§4.5.2).
    Hidden,
}

/// Name, unit and provenance of one feature column.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct FeatureInfo {
    /// Readable, unique name, e.g. `Distance(target center, ball center)`.
    pub name: String,
    /// Unit (`m`, `deg`, an observable's unit, empty for binary features).
    pub unit: String,
    /// What it measures.
    pub kind: FeatureKind,
    /// A 0/1 feature (bit-packed) rather than a continuous one.
    pub binary: bool,
    /// For binary features: how to say it is false (`Distance(a, b) >= Distance(c, d)`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub negation: Option<String>,
    /// Names of dropped features whose column equals this one exactly.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub aliases: Vec<String>,
}

impl FeatureInfo {
    /// A continuous feature.
    pub fn continuous(name: impl Into<String>, unit: impl Into<String>, kind: FeatureKind) -> Self {
        Self {
            name: name.into(),
            unit: unit.into(),
            kind,
            binary: false,
            negation: None,
            aliases: Vec::new(),
        }
    }

    /// A binary feature; `negation` defaults to `not <name>`.
    pub fn binary(name: impl Into<String>, negation: Option<String>, kind: FeatureKind) -> Self {
        Self {
            name: name.into(),
            unit: String::new(),
            kind,
            binary: true,
            negation,
            aliases: Vec::new(),
        }
    }

    /// How to say that this binary feature is false.
    pub fn negated_name(&self) -> String {
        self.negation
            .clone()
            .unwrap_or_else(|| format!("not {}", self.name))
    }
}

/// Which part of an element a view is.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Part {
    /// The geometry itself (circle edge, sphere surface, solid box …).
    Whole,
    /// The centre point of a circle, sphere or box.
    Center,
}

/// How an element slot is resolved in each scene.
#[derive(Clone, Debug)]
enum SlotSource {
    /// A scene element by index.
    Base(usize),
    /// The element carrying role `role` in each scene (`first` in the first scene).
    Role { role: String, first: usize },
    /// The member of `members` closest to (or furthest from) slot `reference`.
    Ranked {
        members: Vec<usize>,
        reference: usize,
        closest: bool,
    },
}

#[derive(Clone, Debug)]
struct Slot {
    name: String,
    source: SlotSource,
    group: Option<usize>,
    /// Physical object the slot belongs to (its name without `center`/`edge`/`surface`):
    /// `ball center` and `ball edge` are one object.
    object: String,
}

/// The object key of a name: the words `center`, `edge` and `surface` removed.
fn object_key(name: &str) -> String {
    name.split(' ')
        .filter(|w| !matches!(*w, "center" | "centre" | "edge" | "surface"))
        .collect::<Vec<_>>()
        .join(" ")
}

#[derive(Clone, Debug)]
struct View {
    slot: usize,
    part: Part,
    point: bool,
}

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

/// A kind tag for the scene layout check.
fn kind_tag(geom: &Geom) -> &'static str {
    match geom {
        Geom::Point { .. } => "point",
        Geom::Segment { .. } => "segment",
        Geom::Circle { .. } => "circle",
        Geom::Box { .. } => "box",
        Geom::Vector { .. } => "vector",
        Geom::Plane { .. } => "plane",
        Geom::Sphere { .. } => "sphere",
    }
}

fn parts_of(geom: &Geom) -> &'static [(Part, &'static str)] {
    match geom {
        Geom::Point { .. } | Geom::Segment { .. } | Geom::Plane { .. } => &[(Part::Whole, "")],
        Geom::Circle { .. } => &[(Part::Center, " center"), (Part::Whole, " edge")],
        Geom::Sphere { .. } => &[(Part::Center, " center"), (Part::Whole, " surface")],
        Geom::Box { .. } => &[(Part::Whole, ""), (Part::Center, " center")],
        Geom::Vector { .. } => &[],
    }
}

fn view_geom(geom: &Geom, part: Part) -> Geom {
    match (part, geom) {
        (Part::Center, Geom::Circle { center, .. })
        | (Part::Center, Geom::Sphere { center, .. })
        | (Part::Center, Geom::Box { center, .. }) => Geom::Point { p: *center },
        _ => geom.clone(),
    }
}

/// The geometry used to rank group members against a reference element: the centre
/// of round elements, the element itself otherwise.
fn reference_geom(geom: &Geom) -> Geom {
    match geom {
        Geom::Circle { center, .. } | Geom::Sphere { center, .. } => Geom::Point { p: *center },
        Geom::Vector { origin, .. } => Geom::Point { p: *origin },
        other => other.clone(),
    }
}

fn point_of(geom: &Geom) -> [f64; 3] {
    match geom {
        Geom::Point { p } => *p,
        Geom::Circle { center, .. } | Geom::Sphere { center, .. } | Geom::Box { center, .. } => {
            *center
        }
        Geom::Segment { a, .. } => *a,
        Geom::Vector { origin, .. } => *origin,
        Geom::Plane { point, .. } => *point,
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
    distances: Vec<(usize, usize)>,
    continuous: Vec<Cont>,
    comparisons: Vec<(u32, u32)>,
    cont_info: Vec<FeatureInfo>,
    bin_info: Vec<FeatureInfo>,
}

impl FeatureSchema {
    /// Builds the schema of `scene`'s layout.
    pub fn new(scene: &Scene, cfg: &FeatureConfig) -> Result<Self, ConditionsError> {
        let layout: Vec<(String, &'static str)> = scene
            .elements
            .iter()
            .map(|e| (e.name.clone(), kind_tag(&e.geom)))
            .collect();
        let mut seen = std::collections::HashSet::new();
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
        let mut obs_seen = std::collections::HashSet::new();
        for (i, o) in scene.observables.iter().enumerate() {
            if !obs_seen.insert(o.name.as_str()) {
                return Err(ConditionsError::field(
                    format!("scene.observables[{i}].name"),
                    format!("duplicate observable name `{}`", o.name),
                ));
            }
        }

        // Slots: base elements, then single-role aliases, then ranked group members.
        let mut slots: Vec<Slot> = scene
            .elements
            .iter()
            .enumerate()
            .map(|(i, e)| Slot {
                name: e.name.clone(),
                source: SlotSource::Base(i),
                group: None,
                object: object_key(&e.name),
            })
            .collect();
        let mut roles: Vec<(String, Vec<usize>)> = Vec::new();
        for (i, e) in scene.elements.iter().enumerate() {
            for r in &e.roles {
                match roles.iter_mut().find(|(name, _)| name == r) {
                    Some((_, m)) => m.push(i),
                    None => roles.push((r.clone(), vec![i])),
                }
            }
        }
        let mut groups: Vec<(String, Vec<usize>)> = Vec::new();
        for (role, members) in roles {
            if members.len() == 1 {
                if !seen.contains(role.as_str()) {
                    slots.push(Slot {
                        object: object_key(&role),
                        source: SlotSource::Role {
                            role: role.clone(),
                            first: members[0],
                        },
                        name: role,
                        group: None,
                    });
                }
            } else {
                groups.push((role, members));
            }
        }
        for (gi, (_, members)) in groups.iter().enumerate() {
            for &m in members {
                slots[m].group = Some(gi);
            }
        }
        if cfg.role_groups {
            let n_base = scene.elements.len();
            for (gi, (role, members)) in groups.iter().enumerate() {
                // "The obstacle closest to X" over a plane and boxes has no single
                // set of parts: groups mixing element kinds are not ranked.
                let k0 = kind_tag(&scene.elements[members[0]].geom);
                if members
                    .iter()
                    .any(|&m| kind_tag(&scene.elements[m].geom) != k0)
                {
                    continue;
                }
                for r in 0..n_base {
                    if members.contains(&r) || matches!(scene.elements[r].geom, Geom::Vector { .. })
                    {
                        continue;
                    }
                    for closest in [true, false] {
                        let word = if closest {
                            "closest to"
                        } else {
                            "furthest from"
                        };
                        slots.push(Slot {
                            object: object_key(&format!(
                                "{role} {word} {}",
                                scene.elements[r].name
                            )),
                            name: format!("{role}\u{0} {word} {}", scene.elements[r].name),
                            source: SlotSource::Ranked {
                                members: members.clone(),
                                reference: r,
                                closest,
                            },
                            group: Some(gi),
                        });
                    }
                }
            }
        }

        // Views of every slot (for ranked slots, parts of the first member's kind; a
        // group mixing kinds takes the parts its members share, checked per scene).
        let mut views = Vec::new();
        let mut view_names = Vec::new();
        let taken: std::collections::HashSet<String> =
            slots.iter().map(|s| s.name.clone()).collect();
        for (si, s) in slots.iter().enumerate() {
            let geom = match &s.source {
                SlotSource::Base(i) | SlotSource::Role { first: i, .. } => &scene.elements[*i].geom,
                SlotSource::Ranked { members, .. } => &scene.elements[members[0]].geom,
            };
            if let SlotSource::Ranked { members, .. } = &s.source
                && members
                    .iter()
                    .any(|m| kind_tag(&scene.elements[*m].geom) != kind_tag(geom))
            {
                return Err(ConditionsError::field(
                    "scene.elements.roles",
                    format!(
                        "role group of `{}` mixes element kinds",
                        s.name.split('\u{0}').next().unwrap_or_default()
                    ),
                ));
            }
            for &(part, suffix) in parts_of(geom) {
                // `ball edge` (a circle) names its curve `ball edge` and its centre
                // `ball center`; a centre that exists as an element already is skipped.
                let (base, suffix) = match s.name.split_once('\u{0}') {
                    Some((role, rest)) => (format!("{role}{suffix}{rest}"), ""),
                    None => {
                        let trimmed = ["edge", "surface"]
                            .iter()
                            .find_map(|w| s.name.strip_suffix(&format!(" {w}")));
                        match (trimmed, part) {
                            (Some(_), Part::Whole) => (s.name.clone(), ""),
                            (Some(t), Part::Center) => (format!("{t} center"), ""),
                            (None, _) => (s.name.clone(), suffix),
                        }
                    }
                };
                let name = format!("{base}{suffix}");
                if part == Part::Center && taken.contains(&name) {
                    continue;
                }
                views.push(View {
                    slot: si,
                    part,
                    point: matches!(geom, Geom::Point { .. }) || part == Part::Center,
                });
                view_names.push(name);
            }
        }
        let slot_names: Vec<String> = slots.iter().map(|s| s.name.replace('\u{0}', "")).collect();

        let mut continuous = Vec::new();
        let mut cont_info = Vec::new();
        for (i, o) in scene.observables.iter().enumerate() {
            continuous.push(Cont::Observable(i));
            cont_info.push(FeatureInfo::continuous(
                &o.name,
                &o.unit,
                FeatureKind::Observable,
            ));
        }
        for (si, s) in slots.iter().enumerate() {
            if !matches!(s.source, SlotSource::Base(_)) {
                continue;
            }
            let SlotSource::Base(i) = s.source else {
                continue;
            };
            let name = &slot_names[si];
            match scene.elements[i].geom {
                Geom::Circle { .. } | Geom::Sphere { .. } => {
                    continuous.push(Cont::Radius(si));
                    cont_info.push(FeatureInfo::continuous(
                        format!("Radius({name})"),
                        "m",
                        FeatureKind::Size,
                    ));
                }
                Geom::Segment { .. } => {
                    continuous.push(Cont::Length(si));
                    cont_info.push(FeatureInfo::continuous(
                        format!("Length({name})"),
                        "m",
                        FeatureKind::Size,
                    ));
                }
                Geom::Vector { .. } => {
                    continuous.push(Cont::Magnitude(si));
                    cont_info.push(FeatureInfo::continuous(
                        format!("Magnitude({name})"),
                        "",
                        FeatureKind::Size,
                    ));
                }
                _ => {}
            }
        }
        if cfg.coordinates {
            for (vi, v) in views.iter().enumerate() {
                if v.point {
                    for (axis, a) in ["X", "Y", "Z"].iter().enumerate() {
                        continuous.push(Cont::Coord(vi, axis));
                        cont_info.push(FeatureInfo::continuous(
                            format!("{a}({})", view_names[vi]),
                            "m",
                            FeatureKind::Coordinate,
                        ));
                    }
                }
            }
        }
        let same_group = |a: usize, b: usize| {
            let (ga, gb) = (slots[a].group, slots[b].group);
            ga.is_some() && ga == gb
        };
        let mut distances = Vec::new();
        for a in 0..views.len() {
            for b in a + 1..views.len() {
                let (sa, sb) = (views[a].slot, views[b].slot);
                if slots[sa].object == slots[sb].object
                    || same_group(sa, sb)
                    || same_source(&slots, sa, sb)
                {
                    continue;
                }
                let d = distances.len();
                distances.push((a, b));
                continuous.push(Cont::Distance(d));
                cont_info.push(FeatureInfo::continuous(
                    format!("Distance({}, {})", view_names[a], view_names[b]),
                    "m",
                    FeatureKind::Distance,
                ));
            }
        }
        if cfg.angles {
            for a in 0..views.len() {
                for b in a + 1..views.len() {
                    let (sa, sb) = (views[a].slot, views[b].slot);
                    if !views[a].point
                        || !views[b].point
                        || slots[sa].object == slots[sb].object
                        || same_group(sa, sb)
                        || same_source(&slots, sa, sb)
                    {
                        continue;
                    }
                    let (na, nb) = (&view_names[a], &view_names[b]);
                    continuous.push(Cont::Bearing(a, b));
                    cont_info.push(FeatureInfo::continuous(
                        format!("AbsAngle({na}, {nb})"),
                        "deg",
                        FeatureKind::Angle,
                    ));
                    continuous.push(Cont::Elevation(a, b));
                    cont_info.push(FeatureInfo::continuous(
                        format!("Elevation({na}, {nb})"),
                        "deg",
                        FeatureKind::Angle,
                    ));
                }
            }
            let directional: Vec<usize> = (0..slots.len())
                .filter(|&si| {
                    let geom = match &slots[si].source {
                        SlotSource::Base(i) | SlotSource::Role { first: i, .. } => {
                            &scene.elements[*i].geom
                        }
                        SlotSource::Ranked { members, .. } => &scene.elements[members[0]].geom,
                    };
                    matches!(geom, Geom::Segment { .. } | Geom::Vector { .. })
                })
                .collect();
            for &si in &directional {
                let n = &slot_names[si];
                continuous.push(Cont::Heading(si));
                cont_info.push(FeatureInfo::continuous(
                    format!("AbsAngle({n})"),
                    "deg",
                    FeatureKind::Angle,
                ));
                continuous.push(Cont::Pitch(si));
                cont_info.push(FeatureInfo::continuous(
                    format!("Elevation({n})"),
                    "deg",
                    FeatureKind::Angle,
                ));
            }
            for (k, &a) in directional.iter().enumerate() {
                for &b in &directional[k + 1..] {
                    if same_group(a, b) || same_source(&slots, a, b) {
                        continue;
                    }
                    continuous.push(Cont::RelAngle(a, b));
                    cont_info.push(FeatureInfo::continuous(
                        format!("RelAngle({}, {})", slot_names[a], slot_names[b]),
                        "deg",
                        FeatureKind::Angle,
                    ));
                }
            }
        }

        let mut comparisons = Vec::new();
        let mut bin_info = Vec::new();
        if cfg.comparisons != Comparisons::None {
            let dist_names: Vec<String> = distances
                .iter()
                .map(|&(a, b)| format!("Distance({}, {})", view_names[a], view_names[b]))
                .collect();
            let obj = |v: usize| slots[views[v].slot].object.as_str();
            for i in 0..distances.len() {
                let (a1, b1) = (obj(distances[i].0), obj(distances[i].1));
                for j in i + 1..distances.len() {
                    let (a2, b2) = (obj(distances[j].0), obj(distances[j].1));
                    let shares = a1 == a2 || a1 == b2 || b1 == a2 || b1 == b2;
                    if cfg.comparisons == Comparisons::Anchored && !shares {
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
        }

        let mut schema = Self {
            layout,
            observables: scene.observables.iter().map(|o| o.name.clone()).collect(),
            slots,
            views,
            distances,
            continuous,
            comparisons,
            cont_info,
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
    fn check_layout(&self, scene: &Scene, index: usize) -> Result<(), ConditionsError> {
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
    fn compute(&self, scene: &Scene) -> (Vec<f32>, Vec<f64>) {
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
fn same_layouts(scenes: &[Scene]) -> bool {
    let Some(first) = scenes.first() else {
        return true;
    };
    scenes.iter().all(|s| {
        s.elements.len() == first.elements.len()
            && s.observables.len() == first.observables.len()
            && layout_key(s).eq(layout_key(first))
    })
}

fn has_nan(geom: &Geom) -> bool {
    let nan3 = |v: &[f64; 3]| v.iter().any(|x| x.is_nan());
    match geom {
        Geom::Point { p } => nan3(p),
        Geom::Segment { a, b } => nan3(a) || nan3(b),
        Geom::Circle { center, radius } | Geom::Sphere { center, radius } => {
            nan3(center) || radius.is_nan()
        }
        Geom::Box { center, half, yaw } => nan3(center) || nan3(half) || yaw.is_nan(),
        Geom::Vector { origin, v } => nan3(origin) || nan3(v),
        Geom::Plane { point, normal } => nan3(point) || nan3(normal),
    }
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

/// Whether two slots always resolve to the same element (an alias and its element).
fn same_source(slots: &[Slot], a: usize, b: usize) -> bool {
    match (&slots[a].source, &slots[b].source) {
        (SlotSource::Base(x), SlotSource::Base(y)) => x == y,
        _ => false,
    }
}

/// Bit-packed binary columns: column `f` occupies words `f·W .. (f+1)·W`.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct BitColumns {
    /// Words per column (`ceil(n_samples / 64)`).
    pub words_per_column: usize,
    /// All words, column after column.
    pub words: Vec<u64>,
}

impl BitColumns {
    /// Empty columns for `n_samples` samples.
    pub fn new(n_samples: usize) -> Self {
        Self {
            words_per_column: n_samples.div_ceil(64),
            words: Vec::new(),
        }
    }
    /// Number of columns.
    pub fn len(&self) -> usize {
        self.words
            .len()
            .checked_div(self.words_per_column)
            .unwrap_or(0)
    }
    /// True when there are no columns.
    pub fn is_empty(&self) -> bool {
        self.words.is_empty()
    }
    /// Words of column `f`.
    pub fn column(&self, f: usize) -> &[u64] {
        &self.words[f * self.words_per_column..(f + 1) * self.words_per_column]
    }
    /// Bit of sample `s` in column `f`.
    pub fn get(&self, f: usize, s: usize) -> bool {
        (self.words[f * self.words_per_column + s / 64] >> (s % 64)) & 1 == 1
    }
    /// Appends a column given as words.
    pub fn push_words(&mut self, w: &[u64]) {
        debug_assert_eq!(w.len(), self.words_per_column);
        self.words.extend_from_slice(w);
    }
    /// Appends a column given as booleans.
    pub fn push_bools(&mut self, bits: &[bool]) {
        let mut col = vec![0u64; self.words_per_column];
        for (s, &b) in bits.iter().enumerate() {
            if b {
                col[s / 64] |= 1 << (s % 64);
            }
        }
        self.words.extend_from_slice(&col);
    }
}

/// One column of a [`FeatureMatrix`].
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum Column {
    /// Index into `continuous`.
    Continuous(usize),
    /// Index into `binary`.
    Binary(usize),
}

/// Experience features of many samples, column-major, with readable names.
#[derive(Clone, Debug, Default)]
pub struct FeatureMatrix {
    /// Number of samples (rows).
    pub n_samples: usize,
    /// Feature descriptions, one per column (continuous ones first).
    pub features: Vec<FeatureInfo>,
    /// Where each feature's column lives.
    pub columns: Vec<Column>,
    /// Continuous columns.
    pub continuous: Vec<Vec<f32>>,
    /// Binary columns, bit-packed.
    pub binary: BitColumns,
    /// Number of features generated before dropping constant and duplicated ones.
    pub generated: usize,
    /// Number of constant features dropped.
    pub dropped_constant: usize,
    /// Number of duplicated features dropped (their names are in `aliases`).
    pub dropped_duplicate: usize,
}

impl FeatureMatrix {
    /// A matrix from ready-made columns (no de-duplication).
    pub fn from_columns(
        cont: Vec<(FeatureInfo, Vec<f32>)>,
        bin: Vec<(FeatureInfo, Vec<bool>)>,
    ) -> Result<Self, ConditionsError> {
        let n = cont
            .first()
            .map(|c| c.1.len())
            .or_else(|| bin.first().map(|b| b.1.len()))
            .unwrap_or(0);
        let mut m = Self {
            n_samples: n,
            binary: BitColumns::new(n),
            ..Default::default()
        };
        for (info, col) in cont {
            if col.len() != n {
                return Err(ConditionsError::field(info.name, "column length differs"));
            }
            m.columns.push(Column::Continuous(m.continuous.len()));
            m.features.push(info);
            m.continuous.push(col);
        }
        for (info, col) in bin {
            if col.len() != n {
                return Err(ConditionsError::field(info.name, "column length differs"));
            }
            m.columns.push(Column::Binary(m.binary.len()));
            m.features.push(info);
            m.binary.push_bools(&col);
        }
        m.generated = m.features.len();
        Ok(m)
    }

    /// Computes every feature of every scene (multi-core) and, when `cfg.dedup`,
    /// drops constant and exactly duplicated columns. Returns the matrix and the
    /// schema (to compute the same features for new scenes).
    pub fn from_scenes(
        scenes: &[Scene],
        cfg: &FeatureConfig,
    ) -> Result<(Self, FeatureSchema), ConditionsError> {
        if scenes.is_empty() {
            return Err(ConditionsError::field(
                "episodes",
                "no scenes: the data set is empty",
            ));
        }
        let normalised;
        let scenes = if same_layouts(scenes) {
            scenes
        } else {
            normalised = normalise_layouts(scenes);
            normalised.as_slice()
        };
        let first = &scenes[0];
        let schema = FeatureSchema::new(first, cfg)?;
        scenes
            .par_iter()
            .enumerate()
            .try_for_each(|(i, s)| schema.check_layout(s, i))?;
        let n = scenes.len();
        let n_cont = schema.cont_info.len();
        let n_bin = schema.comparisons.len();
        let n_dist = schema.distances.len();
        // Each chunk of 64 scenes yields its continuous rows and one word per comparison.
        let chunks: Vec<(Vec<Vec<f32>>, Vec<u64>)> = scenes
            .par_chunks(64)
            .map(|chunk| {
                let k = chunk.len();
                let mut rows = Vec::with_capacity(k);
                let mut dt = vec![0.0f64; n_dist * 64];
                for (s, scene) in chunk.iter().enumerate() {
                    let (vals, d) = schema.compute(scene);
                    for (i, v) in d.into_iter().enumerate() {
                        dt[i * 64 + s] = v;
                    }
                    rows.push(vals);
                }
                let words: Vec<u64> = schema
                    .comparisons
                    .iter()
                    .map(|&(i, j)| {
                        let a = &dt[i as usize * 64..i as usize * 64 + k];
                        let b = &dt[j as usize * 64..j as usize * 64 + k];
                        let mut w = 0u64;
                        for s in 0..k {
                            w |= u64::from(a[s] < b[s]) << s;
                        }
                        w
                    })
                    .collect();
                (rows, words)
            })
            .collect();
        let continuous: Vec<Vec<f32>> = (0..n_cont)
            .into_par_iter()
            .map(|f| {
                let mut col = Vec::with_capacity(n);
                for (rows, _) in &chunks {
                    col.extend(rows.iter().map(|r| r[f]));
                }
                col
            })
            .collect();
        let w = n.div_ceil(64);
        let mut words = vec![0u64; n_bin * w];
        words
            .par_chunks_mut(w.max(1))
            .enumerate()
            .for_each(|(f, col)| {
                if f < n_bin {
                    for (c, (_, ws)) in chunks.iter().enumerate() {
                        col[c] = ws[f];
                    }
                }
            });
        drop(chunks);
        let mut m = Self {
            n_samples: n,
            features: Vec::new(),
            columns: Vec::new(),
            continuous: Vec::new(),
            binary: BitColumns {
                words_per_column: w,
                words: Vec::new(),
            },
            generated: n_cont + n_bin,
            dropped_constant: 0,
            dropped_duplicate: 0,
        };
        let binary = BitColumns {
            words_per_column: w,
            words,
        };
        if cfg.dedup {
            m.push_deduplicated(&schema, continuous, &binary);
        } else {
            for (info, col) in schema.cont_info.iter().zip(continuous) {
                m.columns.push(Column::Continuous(m.continuous.len()));
                m.features.push(info.clone());
                m.continuous.push(col);
            }
            for (f, info) in schema.bin_info.iter().enumerate() {
                m.columns.push(Column::Binary(f));
                m.features.push(info.clone());
            }
            m.binary = binary;
        }
        Ok((m, schema))
    }

    fn push_deduplicated(
        &mut self,
        schema: &FeatureSchema,
        continuous: Vec<Vec<f32>>,
        binary: &BitColumns,
    ) {
        let n = self.n_samples;
        // Continuous: constant when every value has the same bits (NaN included).
        let hashes: Vec<Option<u64>> = continuous
            .par_iter()
            .map(|col| {
                let first = col.first()?.to_bits();
                if col.iter().all(|v| v.to_bits() == first) {
                    return None;
                }
                let mut h = DefaultHasher::new();
                for v in col {
                    v.to_bits().hash(&mut h);
                }
                Some(h.finish())
            })
            .collect();
        let mut by_hash: HashMap<u64, Vec<usize>> = HashMap::new();
        let mut kept_of_raw: Vec<Option<usize>> = Vec::new();
        for (f, (col, h)) in continuous.into_iter().zip(hashes).enumerate() {
            let Some(h) = h else {
                self.dropped_constant += 1;
                kept_of_raw.push(None);
                continue;
            };
            let bucket = by_hash.entry(h).or_default();
            let dup = bucket.iter().copied().find(|&k| {
                let Column::Continuous(c) = self.columns[k] else {
                    return false;
                };
                bits_equal(&self.continuous[c], &col)
            });
            match dup {
                Some(k) => {
                    self.features[k]
                        .aliases
                        .push(schema.cont_info[f].name.clone());
                    self.dropped_duplicate += 1;
                }
                None => {
                    bucket.push(self.features.len());
                    self.columns.push(Column::Continuous(self.continuous.len()));
                    self.features.push(schema.cont_info[f].clone());
                    self.continuous.push(col);
                }
            }
            kept_of_raw.push(Some(f));
        }
        let w = binary.words_per_column;
        let n_bin = schema.bin_info.len();
        let bin_hashes: Vec<Option<u64>> = (0..n_bin)
            .into_par_iter()
            .map(|f| {
                let col = binary.column(f);
                let ones: u32 = col.iter().map(|x| x.count_ones()).sum();
                if ones == 0 || ones as usize == n {
                    return None;
                }
                let mut h = DefaultHasher::new();
                col.hash(&mut h);
                Some(h.finish())
            })
            .collect();
        let mut bin_by_hash: HashMap<u64, Vec<usize>> = HashMap::new();
        let mut out = BitColumns {
            words_per_column: w,
            words: Vec::new(),
        };
        for (f, h) in bin_hashes.into_iter().enumerate() {
            let Some(h) = h else {
                self.dropped_constant += 1;
                continue;
            };
            let col = binary.column(f);
            let bucket = bin_by_hash.entry(h).or_default();
            let dup = bucket.iter().copied().find(|&k| {
                let Column::Binary(c) = self.columns[k] else {
                    return false;
                };
                out.column(c) == col
            });
            match dup {
                Some(k) => {
                    self.features[k]
                        .aliases
                        .push(schema.bin_info[f].name.clone());
                    self.dropped_duplicate += 1;
                }
                None => {
                    bucket.push(self.features.len());
                    self.columns.push(Column::Binary(out.len()));
                    self.features.push(schema.bin_info[f].clone());
                    out.push_words(col);
                }
            }
        }
        self.binary = out;
    }

    /// Appends a continuous column (not de-duplicated), e.g. a hidden feature.
    pub fn push_continuous(
        &mut self,
        info: FeatureInfo,
        col: Vec<f32>,
    ) -> Result<(), ConditionsError> {
        if col.len() != self.n_samples {
            return Err(ConditionsError::field(info.name, "column length differs"));
        }
        if info.binary {
            return Err(ConditionsError::field(info.name, "is not continuous"));
        }
        self.columns.push(Column::Continuous(self.continuous.len()));
        self.features.push(info);
        self.continuous.push(col);
        self.generated += 1;
        Ok(())
    }

    /// Number of feature columns.
    pub fn n_features(&self) -> usize {
        self.features.len()
    }

    /// Value of feature `f` for sample `s` (binary ones as 0/1).
    pub fn value(&self, f: usize, s: usize) -> f64 {
        match self.columns[f] {
            Column::Continuous(c) => f64::from(self.continuous[c][s]),
            Column::Binary(b) => f64::from(u8::from(self.binary.get(b, s))),
        }
    }

    /// Index of the feature with this name (or alias).
    pub fn find(&self, name: &str) -> Option<usize> {
        self.features
            .iter()
            .position(|f| f.name == name)
            .or_else(|| {
                self.features
                    .iter()
                    .position(|f| f.aliases.iter().any(|a| a == name))
            })
    }

    /// Resident size of the columns in bytes (continuous `f32` + bit-packed binary).
    pub fn bytes(&self) -> usize {
        self.continuous.iter().map(|c| c.len() * 4).sum::<usize>() + self.binary.words.len() * 8
    }
}

fn bits_equal(a: &[f32], b: &[f32]) -> bool {
    a.len() == b.len() && a.iter().zip(b).all(|(x, y)| x.to_bits() == y.to_bits())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::app::{Element, Observable};

    fn el(name: &str, roles: &[&str], geom: Geom) -> Element {
        Element {
            name: name.into(),
            roles: roles.iter().map(|r| r.to_string()).collect(),
            geom,
        }
    }

    /// A UAV-like scene with `n` buildings (boxes with roles `building` and
    /// `obstacle`, the latter shared with the ground plane).
    fn city(n: usize, uav_x: f64) -> Scene {
        let mut elements = vec![
            el(
                "uav",
                &["aircraft"],
                Geom::Point {
                    p: [uav_x, 0.0, 50.0],
                },
            ),
            el(
                "heading",
                &["aircraft"],
                Geom::Vector {
                    origin: [uav_x, 0.0, 50.0],
                    v: [1.0, 0.0, 0.0],
                },
            ),
            el(
                "ground",
                &["obstacle"],
                Geom::Plane {
                    point: [0.0; 3],
                    normal: [0.0, 0.0, 1.0],
                },
            ),
            el(
                "goal",
                &[],
                Geom::Point {
                    p: [100.0, 0.0, 50.0],
                },
            ),
        ];
        for i in 0..n {
            elements.push(el(
                &format!("building {i}"),
                &["building", "obstacle"],
                Geom::Box {
                    center: [20.0 + 40.0 * i as f64, 0.0, 10.0],
                    half: [5.0, 5.0, 10.0],
                    yaw: 0.0,
                },
            ));
        }
        Scene {
            elements,
            observables: vec![Observable {
                name: "wind".into(),
                unit: "m/s".into(),
                value: uav_x / 10.0,
            }],
        }
    }

    #[test]
    fn varying_element_sets_are_reached_through_roles() {
        let scenes = vec![city(0, 0.0), city(1, 10.0), city(2, 70.0), city(2, 5.0)];
        let norm = normalise_layouts(&scenes);
        assert!(same_layouts(&norm));
        let names: Vec<&str> = norm[0].elements.iter().map(|e| e.name.as_str()).collect();
        assert!(names.contains(&"building closest to uav"), "{names:?}");
        assert!(names.contains(&"building furthest from goal"), "{names:?}");
        assert!(
            !names.iter().any(|n| n.starts_with("building 0")),
            "{names:?}"
        );
        // The ground is no reference of `obstacle` (it is one); vectors are none at all.
        assert!(!names.contains(&"obstacle closest to ground"), "{names:?}");
        assert!(!names.iter().any(|n| n.ends_with(" heading")), "{names:?}");
        let (m, _) = FeatureMatrix::from_scenes(&scenes, &FeatureConfig::default()).unwrap();
        let f = m
            .find("Distance(uav, building closest to uav)")
            .unwrap_or_else(|| {
                panic!(
                    "{:?}",
                    m.features.iter().map(|f| &f.name).collect::<Vec<_>>()
                )
            });
        // No building: missing. Uav at x = 10: building 0 (x 15..25, z 0..20) is
        // √(5² + 30²) away; at x = 70: building 1 (x 55..65) is √(5² + 30²) too.
        assert!(m.value(f, 0).is_nan());
        let d = (25.0f64 + 900.0).sqrt();
        assert!((m.value(f, 1) - d).abs() < 1e-4, "{}", m.value(f, 1));
        assert!((m.value(f, 2) - d).abs() < 1e-4, "{}", m.value(f, 2));
        let far = m.find("Distance(uav, building furthest from uav)").unwrap();
        // Uav at x = 5: building 1 (x 55..65) is the furthest, √(50² + 30²).
        assert!((m.value(far, 3) - (2500.0f64 + 900.0).sqrt()).abs() < 1e-4);
        // Unchanged layouts are not touched.
        let same = vec![city(1, 0.0), city(1, 3.0)];
        assert_eq!(normalise_layouts(&same)[1], same[1].clone());
    }

    fn scene(ball: [f64; 2], radius: f64) -> Scene {
        let wall = |n: &str, a: [f64; 2], b: [f64; 2]| {
            el(
                n,
                &["wall"],
                Geom::Segment {
                    a: [a[0], a[1], 0.0],
                    b: [b[0], b[1], 0.0],
                },
            )
        };
        Scene {
            elements: vec![
                el("origin", &[], Geom::Point { p: [0.0; 3] }),
                el(
                    "ball",
                    &[],
                    Geom::Circle {
                        center: [ball[0], ball[1], 0.0],
                        radius,
                    },
                ),
                el(
                    "target",
                    &[],
                    Geom::Circle {
                        center: [0.5, 0.5, 0.0],
                        radius: 0.1,
                    },
                ),
                wall("north wall", [-1.0, 1.0], [1.0, 1.0]),
                wall("south wall", [-1.0, -1.0], [1.0, -1.0]),
                wall("east wall", [1.0, -1.0], [1.0, 1.0]),
            ],
            observables: vec![Observable {
                name: "ball mass".into(),
                unit: "kg".into(),
                value: radius * 10.0,
            }],
        }
    }

    #[test]
    fn names_are_unique_and_stable_across_scenes() {
        let cfg = FeatureConfig::default();
        let a = FeatureSchema::new(&scene([0.1, 0.2], 0.05), &cfg).unwrap();
        let b = FeatureSchema::new(&scene([-0.7, 0.4], 0.08), &cfg).unwrap();
        let names = a.names();
        assert_eq!(names, b.names());
        let set: std::collections::HashSet<_> = names.iter().collect();
        assert_eq!(set.len(), names.len());
        for expected in [
            "ball mass",
            "Distance(ball center, target center)",
            "Distance(ball edge, target edge)",
            "Distance(ball center, wall closest to target)",
            "AbsAngle(ball center, target center)",
            "Distance(origin, target center) < Distance(ball center, target edge)",
        ] {
            assert!(names.contains(&expected), "missing {expected}");
        }
    }

    #[test]
    fn values_match_geometry_and_roles_resolve_per_scene() {
        let cfg = FeatureConfig::default();
        let s = scene([0.0, 0.8], 0.1);
        let schema = FeatureSchema::new(&s, &cfg).unwrap();
        let v = schema.values(&s).unwrap();
        let at = |n: &str| v[schema.names().iter().position(|x| *x == n).unwrap()];
        assert!((at("Distance(origin, ball center)") - 0.8).abs() < 1e-6);
        assert!((at("Distance(origin, ball edge)") - 0.7).abs() < 1e-6);
        // Ball centre (0, 0.8) is 0.2 from the north wall, the one closest to the ball.
        assert!((at("Distance(origin, wall closest to ball)") - 1.0).abs() < 1e-6);
        assert!((at("Distance(target center, wall furthest from ball)") - 1.5).abs() < 1e-6);
        assert!((at("AbsAngle(origin, ball center)") - 90.0).abs() < 1e-4);
        assert_eq!(
            at("Distance(origin, ball center) < Distance(origin, ball edge)"),
            0.0
        );
    }

    #[test]
    fn matrix_drops_constant_and_duplicates_but_keeps_names() {
        let scenes: Vec<Scene> = (0..130)
            .map(|i| {
                let t = i as f64 / 130.0;
                scene([t - 0.5, 0.3 * t], 0.02 + 0.05 * t)
            })
            .collect();
        let cfg = FeatureConfig::default();
        let (m, schema) = FeatureMatrix::from_scenes(&scenes, &cfg).unwrap();
        assert_eq!(m.generated, schema.names().len());
        assert_eq!(
            m.generated,
            m.n_features() + m.dropped_constant + m.dropped_duplicate
        );
        // Target is fixed: its coordinates are constant and dropped.
        assert!(m.find("X(target center)").is_none());
        // Radius(ball) equals ball mass / 10 only in value, not bits, so both stay;
        // `ball mass` comes first.
        assert!(m.find("ball mass").is_some());
        // Every dropped duplicate is findable by name, and equals its kept column.
        let (full, _) = FeatureMatrix::from_scenes(
            &scenes,
            &FeatureConfig {
                dedup: false,
                ..cfg.clone()
            },
        )
        .unwrap();
        for (k, info) in m.features.iter().enumerate() {
            for alias in &info.aliases {
                let j = full.find(alias).unwrap();
                for s in [0, 63, 64, 129] {
                    assert_eq!(full.value(j, s), m.value(k, s), "{alias}");
                }
            }
        }
        // Column values agree with the per-scene computation.
        let vals = schema.values(&scenes[77]).unwrap();
        let names = schema.names();
        for (k, info) in m.features.iter().enumerate().step_by(97) {
            let j = names.iter().position(|n| *n == info.name).unwrap();
            assert_eq!(m.value(k, 77) as f32, vals[j] as f32, "{}", info.name);
        }
    }

    /// A Pusher-style scene: `ball center`/`ball edge` as separate elements and the
    /// role `wall closest to ball` moving between walls from scene to scene.
    fn role_scene(ball_y: f64) -> Scene {
        let closest_north = ball_y > 0.0;
        let wall = |n: &str, y: f64, closest: bool| {
            let roles: &[&str] = if closest {
                &["wall closest to ball"]
            } else {
                &[]
            };
            el(
                n,
                roles,
                Geom::Segment {
                    a: [-1.0, y, 0.0],
                    b: [1.0, y, 0.0],
                },
            )
        };
        Scene {
            elements: vec![
                el("origin", &[], Geom::Point { p: [0.0; 3] }),
                el(
                    "ball center",
                    &[],
                    Geom::Point {
                        p: [0.0, ball_y, 0.0],
                    },
                ),
                el(
                    "ball edge",
                    &[],
                    Geom::Circle {
                        center: [0.0, ball_y, 0.0],
                        radius: 0.1,
                    },
                ),
                wall("north wall", 1.0, closest_north),
                wall("south wall", -1.0, !closest_north),
            ],
            observables: vec![],
        }
    }

    #[test]
    fn per_scene_roles_and_split_circle_names() {
        let cfg = FeatureConfig::default();
        let a = role_scene(0.5);
        let b = role_scene(-0.7);
        let schema = FeatureSchema::new(&a, &cfg).unwrap();
        let names = schema.names();
        assert!(
            !names.iter().any(|n| n.contains("edge center")),
            "{names:?}"
        );
        // Centre and edge of the ball are one object: no distance between them.
        assert!(!names.contains(&"Distance(ball center, ball edge)"));
        let at = |s: &Scene, n: &str| {
            let v = schema.values(s).unwrap();
            v[names
                .iter()
                .position(|x| *x == n)
                .unwrap_or_else(|| panic!("{n}"))]
        };
        let n = "Distance(origin, wall closest to ball)";
        assert!((at(&a, n) - 1.0).abs() < 1e-9);
        assert!((at(&b, n) - 1.0).abs() < 1e-9);
        let n = "Distance(ball edge, wall closest to ball)";
        assert!((at(&a, n) - 0.4).abs() < 1e-6, "{}", at(&a, n));
        assert!((at(&b, n) - 0.2).abs() < 1e-6, "{}", at(&b, n));
        // The role must exist in every scene.
        let mut c = role_scene(0.5);
        c.elements[3].roles.clear();
        assert!(FeatureMatrix::from_scenes(&[a, c], &cfg).is_err());
    }

    #[test]
    fn layout_mismatch_keeps_only_what_every_scene_has() {
        // An element that is not in every scene and has no role cannot mean the same
        // thing everywhere: it is left out (and so is an observable some scenes lack).
        let mut b = scene([0.0, 0.0], 0.1);
        b.elements[1].name = "puck".into();
        b.observables.clear();
        let cfg = FeatureConfig {
            dedup: false,
            ..FeatureConfig::default()
        };
        let (m, _) = FeatureMatrix::from_scenes(&[scene([0.3, 0.0], 0.1), b], &cfg).unwrap();
        let all: Vec<&str> = m
            .features
            .iter()
            .flat_map(|f| {
                std::iter::once(f.name.as_str()).chain(f.aliases.iter().map(|a| a.as_str()))
            })
            .collect();
        assert!(
            !all.iter().any(|n| n.contains("ball") || n.contains("puck")),
            "{all:?}"
        );
        assert!(all.iter().any(|n| n.contains("origin")), "{all:?}");
        assert!(FeatureMatrix::from_scenes(&[], &FeatureConfig::default()).is_err());
    }
}
