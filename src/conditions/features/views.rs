//! Slots and views: what the features are measured between.
//!
//! A *slot* is an element as the features see it: a scene element (`Base`), a role
//! carried by exactly one element (`Role`, an alias under the role's name), or, for
//! a role carried by several elements (a *group*), the member closest to or furthest
//! from another element (`Ranked`), resolved per scene. A *view* is a part of a
//! slot: a circle gives `<name> center` (a point) and `<name> edge` (the curve), a
//! sphere `<name> center` and `<name> surface`, a box `<name>` (the solid) and
//! `<name> center`; points, segments and planes are themselves; vectors have no
//! view (they take part in angles only).

use std::collections::HashSet;

use super::super::ConditionsError;
use crate::app::{Geom, Scene};

/// Which part of an element a view is.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(super) enum Part {
    /// The geometry itself (circle edge, sphere surface, solid box …).
    Whole,
    /// The centre point of a circle, sphere or box.
    Center,
}

/// How an element slot is resolved in each scene.
#[derive(Clone, Debug)]
pub(super) enum SlotSource {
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

/// An element as the features see it (see the module docs).
#[derive(Clone, Debug)]
pub(super) struct Slot {
    /// Name; a ranked slot's role is followed by `\u{0}` (where a view's part goes).
    pub(super) name: String,
    /// How it is resolved in each scene.
    pub(super) source: SlotSource,
    /// The role group its element belongs to.
    pub(super) group: Option<usize>,
    /// Physical object the slot belongs to (its name without `center`/`edge`/`surface`):
    /// `ball center` and `ball edge` are one object.
    pub(super) object: String,
}

/// The object key of a name: the words `center`, `edge` and `surface` removed.
fn object_key(name: &str) -> String {
    name.split(' ')
        .filter(|w| !matches!(*w, "center" | "centre" | "edge" | "surface"))
        .collect::<Vec<_>>()
        .join(" ")
}

/// One part of a slot.
#[derive(Clone, Debug)]
pub(super) struct View {
    /// The slot it belongs to.
    pub(super) slot: usize,
    /// Which part of it.
    pub(super) part: Part,
    /// A point (coordinates and angles are defined).
    pub(super) point: bool,
}

/// A kind tag for the scene layout check.
pub(super) fn kind_tag(geom: &Geom) -> &'static str {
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

/// The parts of an element's views, with their name suffixes.
fn parts_of(geom: &Geom) -> &'static [(Part, &'static str)] {
    match geom {
        Geom::Point { .. } | Geom::Segment { .. } | Geom::Plane { .. } => &[(Part::Whole, "")],
        Geom::Circle { .. } => &[(Part::Center, " center"), (Part::Whole, " edge")],
        Geom::Sphere { .. } => &[(Part::Center, " center"), (Part::Whole, " surface")],
        Geom::Box { .. } => &[(Part::Whole, ""), (Part::Center, " center")],
        Geom::Vector { .. } => &[],
    }
}

/// The geometry of one part of an element.
pub(super) fn view_geom(geom: &Geom, part: Part) -> Geom {
    match (part, geom) {
        (Part::Center, Geom::Circle { center, .. })
        | (Part::Center, Geom::Sphere { center, .. })
        | (Part::Center, Geom::Box { center, .. }) => Geom::Point { p: *center },
        _ => geom.clone(),
    }
}

/// The geometry used to rank group members against a reference element: the centre
/// of round elements, the element itself otherwise.
pub(super) fn reference_geom(geom: &Geom) -> Geom {
    match geom {
        Geom::Circle { center, .. } | Geom::Sphere { center, .. } => Geom::Point { p: *center },
        Geom::Vector { origin, .. } => Geom::Point { p: *origin },
        other => other.clone(),
    }
}

/// The point of a view (the anchor of any other geometry).
pub(super) fn point_of(geom: &Geom) -> [f64; 3] {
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

/// Whether two slots always resolve to the same element (an alias and its element).
fn same_source(slots: &[Slot], a: usize, b: usize) -> bool {
    match (&slots[a].source, &slots[b].source) {
        (SlotSource::Base(x), SlotSource::Base(y)) => x == y,
        _ => false,
    }
}

/// Whether any number of the geometry is NaN (a role without a member in a scene).
pub(super) fn has_nan(geom: &Geom) -> bool {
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

/// The slots and views of one scene layout, with the names features use for them.
#[derive(Clone, Debug)]
pub(super) struct Views {
    /// Base elements, then single-role aliases, then ranked group members.
    pub(super) slots: Vec<Slot>,
    /// The views of every slot, in slot order.
    pub(super) views: Vec<View>,
    /// Name of each view (`ball center`, `wall closest to ball` …).
    pub(super) view_names: Vec<String>,
    /// Name of each slot as features name it (the `\u{0}` marker removed).
    pub(super) slot_names: Vec<String>,
}

impl Views {
    /// Derives the slots (ranked ones only with `role_groups`) and views of `scene`.
    pub(super) fn new(scene: &Scene, role_groups: bool) -> Result<Self, ConditionsError> {
        let slots = slots(scene, role_groups);
        let (views, view_names) = views(scene, &slots)?;
        let slot_names = slots.iter().map(|s| s.name.replace('\u{0}', "")).collect();
        Ok(Self {
            slots,
            views,
            view_names,
            slot_names,
        })
    }

    /// Whether slots `a` and `b` are members of one role group.
    pub(super) fn same_group(&self, a: usize, b: usize) -> bool {
        let (ga, gb) = (self.slots[a].group, self.slots[b].group);
        ga.is_some() && ga == gb
    }

    /// Whether slots `a` and `b` are one physical object (`ball center`, `ball edge`).
    pub(super) fn same_object(&self, a: usize, b: usize) -> bool {
        self.slots[a].object == self.slots[b].object
    }

    /// Whether slots `a` and `b` always resolve to one element (an alias and its element).
    pub(super) fn same_source(&self, a: usize, b: usize) -> bool {
        same_source(&self.slots, a, b)
    }

    /// The object key of view `v`'s slot.
    pub(super) fn object_of_view(&self, v: usize) -> &str {
        self.slots[self.views[v].slot].object.as_str()
    }

    /// The geometry slot `si` has in `scene` before resolution: its element's, or
    /// the first member's for a ranked slot.
    pub(super) fn template_geom<'s>(&self, scene: &'s Scene, si: usize) -> &'s Geom {
        template_geom(scene, &self.slots[si])
    }
}

/// See [`Views::template_geom`].
fn template_geom<'s>(scene: &'s Scene, s: &Slot) -> &'s Geom {
    match &s.source {
        SlotSource::Base(i) | SlotSource::Role { first: i, .. } => &scene.elements[*i].geom,
        SlotSource::Ranked { members, .. } => &scene.elements[members[0]].geom,
    }
}

/// Slots: base elements, then single-role aliases, then (with `role_groups`) the
/// ranked members of role groups.
fn slots(scene: &Scene, role_groups: bool) -> Vec<Slot> {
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
    let groups = role_slots(scene, &mut slots);
    if role_groups {
        ranked_slots(scene, &groups, &mut slots);
    }
    slots
}

/// Adds an alias slot for every role carried by exactly one element (unless an
/// element has the role's name), marks the members of the other roles' groups, and
/// returns those groups (role, members) in order of first appearance.
fn role_slots(scene: &Scene, slots: &mut Vec<Slot>) -> Vec<(String, Vec<usize>)> {
    let seen: HashSet<&str> = scene.elements.iter().map(|e| e.name.as_str()).collect();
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
    groups
}

/// Adds `<role> closest to <x>` and `<role> furthest from <x>` for every group and
/// every other non-vector base element `x`.
fn ranked_slots(scene: &Scene, groups: &[(String, Vec<usize>)], slots: &mut Vec<Slot>) {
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
            if members.contains(&r) || matches!(scene.elements[r].geom, Geom::Vector { .. }) {
                continue;
            }
            for closest in [true, false] {
                let word = if closest {
                    "closest to"
                } else {
                    "furthest from"
                };
                slots.push(Slot {
                    object: object_key(&format!("{role} {word} {}", scene.elements[r].name)),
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

/// Views of every slot, with their names (for ranked slots, parts of the first
/// member's kind; a group mixing kinds is an error).
fn views(scene: &Scene, slots: &[Slot]) -> Result<(Vec<View>, Vec<String>), ConditionsError> {
    let mut views = Vec::new();
    let mut view_names = Vec::new();
    let taken: HashSet<String> = slots.iter().map(|s| s.name.clone()).collect();
    for (si, s) in slots.iter().enumerate() {
        let geom = template_geom(scene, s);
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
    Ok((views, view_names))
}
