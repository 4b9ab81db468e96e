//! Geometric description of a scenario at mission start ([`Scene`]): named
//! elements (points, segments, circles, boxes, vectors, planes, spheres) with role
//! labels, plus non-geometric observables. The conditions module generates
//! experience features from it. 2-D applications use z = 0.

use serde::{Deserialize, Serialize};

/// A geometric primitive. Coordinates are in metres, in the application's frame.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum Geom {
    /// A point.
    Point {
        /// Position.
        p: [f64; 3],
    },
    /// A line segment from `a` to `b`.
    Segment {
        /// Start.
        a: [f64; 3],
        /// End.
        b: [f64; 3],
    },
    /// A circle (2-D disc edge) in the plane z = center.z.
    Circle {
        /// Centre.
        center: [f64; 3],
        /// Radius.
        radius: f64,
    },
    /// An axis-aligned box (rotated by `yaw` about z).
    Box {
        /// Centre.
        center: [f64; 3],
        /// Half extents.
        half: [f64; 3],
        /// Rotation about z in radians.
        yaw: f64,
    },
    /// A free vector (direction and magnitude) anchored at `origin`.
    Vector {
        /// Anchor.
        origin: [f64; 3],
        /// Components.
        v: [f64; 3],
    },
    /// An infinite plane.
    Plane {
        /// A point on it.
        point: [f64; 3],
        /// Unit normal.
        normal: [f64; 3],
    },
    /// A sphere.
    Sphere {
        /// Centre.
        center: [f64; 3],
        /// Radius.
        radius: f64,
    },
}

/// A named geometric element.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Element {
    /// Readable name, e.g. `target center`, `link 2`.
    pub name: String,
    /// Role labels, e.g. `wall closest to target`.
    #[serde(default)]
    pub roles: Vec<String>,
    /// Its geometry.
    pub geom: Geom,
}

/// A non-geometric observable at mission start (ball mass, temperature …).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Observable {
    /// Readable name, e.g. `ball radius`.
    pub name: String,
    /// Unit.
    pub unit: String,
    /// Value.
    pub value: f64,
}

/// The scene of one scenario.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Scene {
    /// Geometric elements.
    pub elements: Vec<Element>,
    /// Non-geometric observables.
    pub observables: Vec<Observable>,
}
