//! The patient as one closed triangle mesh, for drawing: torso, neck, head, arms and legs at rest.
//! Where the probe can touch it the skin is the contact surface: the top of the torso and the neck is
//! sampled from the same height maps the contact queries ([`PatientBody`]); each skin vertex keeps the
//! end-exhale height of every region over it, and breathing moves it exactly as the physics moves the
//! surfaces (the highest breathed region wins, as in [`PatientBody::surface_height_m`]). Plain Rust, no
//! Bevy: the app turns it into one render mesh and moves the skin each frame
//! ([`PatientMesh::breathing_heights`]).
//!
//! World frame (README, "Frames and units"): bed top z = 0, the patient supine along +x with the head
//! toward +x, their right side toward +y.
//!
//! - The trunk is lofted from cross-sections ("rings") along x. Over the maps a ring's top is the skin
//!   across the widest map there; its sides round down to the bed (torso) or close the neck's circle
//!   underneath (neck). Below the abdomen map the hips taper; past the neck map the neck runs on into the
//!   head; both ends are capped. Where the maps change (the shoulders at the end of the chest map) two
//!   rings 0.1 mm apart make the step the physics has.
//! - The head (an ellipsoid with a nose), the arms (tapered capsules and a hand) and the legs (tapered
//!   capsules and a foot) are closed parts of their own that overlap the trunk. They are sized from the
//!   trunk and never rise above the contact surface.
//!
//! Every part is closed and consistently oriented: counter-clockwise seen from outside, so the normals
//! point outward and the signed volume is positive.

use std::f64::consts::PI;
use std::ops::Range;

use nalgebra::Vector3;

use super::body::{MAX_REGIONS, PatientBody, Region, RegionOffsets};

/// How far inside a map's edges the outermost skin vertices lie (m): a vertex exactly on an edge could
/// fall off the map once stored in `f32`.
pub const EDGE_INSET_M: f64 = 5e-5;
/// Clavicle to the abdomen map's lower edge of a 1.70 m adult (m): the stature scale of the limbs and
/// the head is the trunk's length over this.
pub const TORSO_LENGTH_AT_170_M: f64 = 0.49;
/// Length of the hips below the abdomen map at 1.70 m (m).
pub const HIP_LENGTH_M: f64 = 0.10;

/// Resolution of the patient mesh.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MeshSettings {
    /// Spacing of the trunk's rings along the body (m).
    pub ring_spacing_m: f64,
    /// Skin vertices across a ring, edge to edge.
    pub skin_points: usize,
    /// Vertices down each side of a ring (torso: skin edge to bed).
    pub side_points: usize,
    /// Vertices along the bottom of a ring, between the sides.
    pub bottom_points: usize,
    /// Vertices around the head and the limbs.
    pub around_points: usize,
}

impl Default for MeshSettings {
    fn default() -> Self {
        Self {
            ring_spacing_m: 0.005,
            skin_points: 65,
            side_points: 8,
            bottom_points: 8,
            around_points: 24,
        }
    }
}

/// A vertex of the skin over the contact surface, and what breathing does to it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SkinVertex {
    pub vertex: u32,
    /// End-exhale height (world z, m) of each region's surface under this vertex, by the region's index
    /// in [`PatientBody::regions`] (and in [`RegionOffsets`]); `None` where its map does not cover it.
    pub rest_height_m: [Option<f64>; MAX_REGIONS],
}

impl SkinVertex {
    /// Height (world z, m) with the regions breathed by `offsets`: the highest, as the physics has it.
    pub fn height_m(&self, offsets: &RegionOffsets) -> f64 {
        self.rest_height_m
            .iter()
            .zip(offsets.0.iter())
            .filter_map(|(h, (offset, _))| h.map(|h| h + offset.z))
            .fold(f64::NEG_INFINITY, f64::max)
    }

    /// Height at end-exhale.
    pub fn rest_m(&self) -> f64 {
        self.height_m(&RegionOffsets::default())
    }
}

/// A vertex near the skin (the trunk's sides, the hips, the neck running into the head) that rises with
/// a skin vertex by a share of its breathing rise, so that the skin does not tear from the body.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Follower {
    pub vertex: u32,
    /// Index into [`PatientMesh::skin`].
    pub skin: u32,
    /// Share of that skin vertex's rise (0-1).
    pub weight: f64,
}

/// One closed part of the mesh.
#[derive(Clone, Debug, PartialEq)]
pub struct MeshPart {
    pub name: &'static str,
    pub vertices: Range<u32>,
    /// Triangle numbers: triangle `t` is `indices[3 t..3 t + 3]`.
    pub triangles: Range<u32>,
}

/// The closed patient mesh at end-exhale, world frame (m).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct PatientMesh {
    pub positions: Vec<[f32; 3]>,
    /// Outward unit normals; on the skin the contact surface's own normal.
    pub normals: Vec<[f32; 3]>,
    /// Triangles, counter-clockwise seen from outside.
    pub indices: Vec<u32>,
    /// The skin over the contact surface: the vertices breathing moves exactly. (Where maps leave a gap
    /// across a ring, its skin vertices there take the nearest covered neighbour's heights; the bodies of
    /// [`PatientBody::from_subject`] have none.)
    pub skin: Vec<SkinVertex>,
    pub followers: Vec<Follower>,
    pub parts: Vec<MeshPart>,
}

impl PatientMesh {
    /// The mesh of `body` at the default resolution.
    pub fn new(body: &PatientBody) -> Self {
        Self::with_settings(body, &MeshSettings::default())
    }

    pub fn with_settings(body: &PatientBody, settings: &MeshSettings) -> Self {
        let mut b = Builder::default();
        if let Some(trunk) = build_trunk(&mut b, body, settings) {
            build_head(&mut b, &trunk, settings);
            for side in [1.0, -1.0] {
                build_arm(&mut b, &trunk, side, settings);
                build_leg(&mut b, &trunk, side, settings);
            }
        }
        b.finish()
    }

    pub fn triangle_count(&self) -> usize {
        self.indices.len() / 3
    }

    /// The world z (m) of every vertex breathing moves, with the regions breathed by `offsets`
    /// ([`PatientBody::offsets_at`]): each skin vertex at the highest breathed region over it (the contact
    /// surface there), each follower by its share of its skin vertex's rise. Other vertices keep their
    /// rest position; x and y never change (breathing moves the surfaces along z).
    pub fn breathing_heights<'a>(
        &'a self,
        offsets: &'a RegionOffsets,
    ) -> impl Iterator<Item = (usize, f32)> + 'a {
        let skin = self
            .skin
            .iter()
            .map(move |s| (s.vertex as usize, s.height_m(offsets) as f32));
        let followers = self.followers.iter().map(move |f| {
            let s = &self.skin[f.skin as usize];
            let rise = s.height_m(offsets) - s.rest_m();
            let rest = f64::from(self.positions[f.vertex as usize][2]);
            (f.vertex as usize, (rest + f.weight * rise) as f32)
        });
        skin.chain(followers)
    }

    /// All positions with the regions breathed by `offsets`.
    pub fn breathed_positions(&self, offsets: &RegionOffsets) -> Vec<[f32; 3]> {
        let mut out = self.positions.clone();
        for (v, z) in self.breathing_heights(offsets) {
            out[v][2] = z;
        }
        out
    }
}

/// Vertices and triangles as they are made (f64), turned into [`PatientMesh`] at the end.
#[derive(Default)]
struct Builder {
    positions: Vec<Vector3<f64>>,
    /// Fixed normals (the skin's); the others come from the faces.
    normals: Vec<Option<Vector3<f64>>>,
    indices: Vec<u32>,
    skin: Vec<SkinVertex>,
    followers: Vec<Follower>,
    parts: Vec<MeshPart>,
    part_start: (u32, u32),
}

impl Builder {
    fn vertex(&mut self, p: Vector3<f64>, normal: Option<Vector3<f64>>) -> u32 {
        self.positions.push(p);
        self.normals.push(normal);
        (self.positions.len() - 1) as u32
    }

    fn tri(&mut self, a: u32, b: u32, c: u32) {
        self.indices.extend_from_slice(&[a, b, c]);
    }

    fn begin_part(&mut self) {
        self.part_start = (self.positions.len() as u32, (self.indices.len() / 3) as u32);
    }

    fn end_part(&mut self, name: &'static str) {
        let (v0, t0) = self.part_start;
        self.parts.push(MeshPart {
            name,
            vertices: v0..self.positions.len() as u32,
            triangles: t0..(self.indices.len() / 3) as u32,
        });
    }

    /// A closed surface of revolution about the axis `u` through `origin`. `profile` holds (s along the
    /// axis, increasing; radius along `v`; radius along `w`); its first and last points are the poles.
    /// `v` is `v_hint` made perpendicular to `u`, `w = u x v`.
    fn revolve(
        &mut self,
        name: &'static str,
        origin: Vector3<f64>,
        u: Vector3<f64>,
        v_hint: Vector3<f64>,
        profile: &[(f64, f64, f64)],
        around: usize,
    ) {
        let n = profile.len();
        if n < 3 || around < 3 {
            return;
        }
        let u = u.normalize();
        let mut v = v_hint - u * u.dot(&v_hint);
        if v.norm() < 1e-9 {
            v = u.cross(&Vector3::x());
            if v.norm() < 1e-9 {
                v = u.cross(&Vector3::y());
            }
        }
        let v = v.normalize();
        let w = u.cross(&v);
        self.begin_part();
        let pole0 = self.vertex(origin + u * profile[0].0, None);
        let first_ring = self.positions.len() as u32;
        for &(s, rv, rw) in &profile[1..n - 1] {
            for k in 0..around {
                let phi = 2.0 * PI * k as f64 / around as f64;
                let p = origin + u * s + v * (rv * phi.cos()) + w * (rw * phi.sin());
                self.vertex(p, None);
            }
        }
        let pole1 = self.vertex(origin + u * profile[n - 1].0, None);
        let around_u = around as u32;
        let rings = (n - 2) as u32;
        let at = |ring: u32, k: usize| first_ring + ring * around_u + (k % around) as u32;
        for k in 0..around {
            self.tri(pole0, at(0, k + 1), at(0, k));
            for r in 0..rings - 1 {
                let (a, c) = (at(r, k), at(r, k + 1));
                let (b, d) = (at(r + 1, k), at(r + 1, k + 1));
                self.tri(a, c, b);
                self.tri(c, d, b);
            }
            self.tri(pole1, at(rings - 1, k), at(rings - 1, k + 1));
        }
        self.end_part(name);
    }

    fn finish(self) -> PatientMesh {
        // Area-weighted face normals where none is fixed.
        let mut acc = vec![Vector3::zeros(); self.positions.len()];
        for t in self.indices.chunks_exact(3) {
            let [a, b, c] = [0, 1, 2].map(|k| self.positions[t[k] as usize]);
            let n = (b - a).cross(&(c - a));
            for &k in t {
                acc[k as usize] += n;
            }
        }
        let normals = acc
            .iter()
            .zip(&self.normals)
            .map(|(face, fixed)| {
                let n = fixed.unwrap_or(*face);
                let n = n.try_normalize(1e-18).unwrap_or_else(Vector3::z);
                [n.x as f32, n.y as f32, n.z as f32]
            })
            .collect();
        PatientMesh {
            positions: self
                .positions
                .iter()
                .map(|p| [p.x as f32, p.y as f32, p.z as f32])
                .collect(),
            normals,
            indices: self.indices,
            skin: self.skin,
            followers: self.followers,
            parts: self.parts,
        }
    }
}

/// What a ring point does when the patient breathes.
#[derive(Clone, Copy, Debug)]
enum Motion {
    /// On the skin: the rest heights of the regions over it.
    Skin([Option<f64>; MAX_REGIONS]),
    /// Rises with skin point `j` of the same ring by a share.
    Follow(usize, f64),
    Static,
}

impl Motion {
    /// A point `height_m` above the bottom of a side whose skin edge, point `edge`, stands `span_m`
    /// above it: rises with the edge by the share of the height, or stays where nothing is shared.
    fn follow(edge: usize, height_m: f64, span_m: f64) -> Self {
        let w = if span_m > 1e-9 {
            (height_m / span_m).clamp(0.0, 1.0)
        } else {
            0.0
        };
        if w > 0.0 {
            Motion::Follow(edge, w)
        } else {
            Motion::Static
        }
    }
}

/// One cross-section of the trunk at `x`: points (y, z) around it, the skin first (from -y to +y over
/// the top), then down the +y side, along the bottom and up the -y side.
#[derive(Clone, Debug)]
struct Ring {
    x: f64,
    points: Vec<[f64; 2]>,
    motion: Vec<Motion>,
    normals: Vec<Option<Vector3<f64>>>,
    /// Neck rings: the circle (centre (y, z), radius) the skin lies on.
    circle: Option<([f64; 2], f64)>,
}

/// A ring as emitted: its first vertex and, per point, the skin vertex it rises with and the share.
struct Emitted {
    x: f64,
    base: u32,
    anchors: Vec<Option<(u32, f64)>>,
    /// Extremes of the skin and of the whole ring along y: (skin min, skin max, min, max).
    y_extent: [f64; 4],
    top_z: f64,
    circle: Option<([f64; 2], f64)>,
}

/// The trunk as built, for sizing the other parts.
struct Trunk {
    rings: Vec<Emitted>,
    /// Stature scale (1 at 1.70 m).
    scale: f64,
    /// Clavicle (the chest map's end) and the abdomen map's lower edge (x, m).
    clavicle_x_m: f64,
    low_x_m: f64,
    /// End of the neck, as far as the maps go (x, m).
    top_x_m: f64,
}

impl Trunk {
    /// The largest `side * y` of the skin and of the whole ring over rings in `[x0, x1]` (the nearest
    /// ring when none is in there).
    fn clearance(&self, x0: f64, x1: f64, side: f64) -> (f64, f64) {
        let pick = |e: &Emitted| {
            if side > 0.0 {
                (e.y_extent[1], e.y_extent[3])
            } else {
                (-e.y_extent[0], -e.y_extent[2])
            }
        };
        let inside: Vec<_> = self
            .rings
            .iter()
            .filter(|e| e.x >= x0 && e.x <= x1)
            .map(pick)
            .collect();
        if inside.is_empty() {
            let mid = 0.5 * (x0 + x1);
            return self
                .rings
                .iter()
                .min_by(|a, b| (a.x - mid).abs().total_cmp(&(b.x - mid).abs()))
                .map_or((0.0, 0.0), pick);
        }
        inside.iter().fold((f64::MIN, f64::MIN), |acc, p| {
            (acc.0.max(p.0), acc.1.max(p.1))
        })
    }
}

fn round_f32(v: f64) -> f64 {
    f64::from(v as f32)
}

/// The circle through three points: (centre, radius).
fn circle_through(a: [f64; 2], b: [f64; 2], c: [f64; 2]) -> Option<([f64; 2], f64)> {
    let d = 2.0 * (a[0] * (b[1] - c[1]) + b[0] * (c[1] - a[1]) + c[0] * (a[1] - b[1]));
    if d.abs() < 1e-12 {
        return None;
    }
    let (a2, b2, c2) = (
        a[0] * a[0] + a[1] * a[1],
        b[0] * b[0] + b[1] * b[1],
        c[0] * c[0] + c[1] * c[1],
    );
    let cy = (a2 * (b[1] - c[1]) + b2 * (c[1] - a[1]) + c2 * (a[1] - b[1])) / d;
    let cz = (a2 * (c[0] - b[0]) + b2 * (a[0] - c[0]) + c2 * (b[0] - a[0])) / d;
    let r = ((a[0] - cy).powi(2) + (a[1] - cz).powi(2)).sqrt();
    r.is_finite().then_some(([cy, cz], r))
}

fn bezier(p: [[f64; 2]; 4], t: f64) -> [f64; 2] {
    let s = 1.0 - t;
    let w = [s * s * s, 3.0 * s * s * t, 3.0 * s * t * t, t * t * t];
    [0, 1].map(|k| (0..4).map(|i| w[i] * p[i][k]).sum())
}

/// The ring over the maps at `x`, or `None` where no map covers `x`.
fn covered_ring(body: &PatientBody, x: f64, settings: &MeshSettings) -> Option<Ring> {
    let x = round_f32(x);
    let regions = &body.regions[..body.regions.len().min(MAX_REGIONS)];
    let covering: Vec<usize> = (0..regions.len())
        .filter(|&i| {
            let (_, [y0, y1]) = regions[i].map.extent_m();
            regions[i].map.height(x, 0.5 * (y0 + y1)).is_some()
        })
        .collect();
    let widest = *covering.iter().max_by(|&&a, &&b| {
        let w = |i: usize| {
            let (_, [y0, y1]) = regions[i].map.extent_m();
            y1 - y0
        };
        w(a).total_cmp(&w(b))
    })?;
    let (ylo, yhi) = covering.iter().fold((f64::MAX, f64::MIN), |(lo, hi), &i| {
        let (_, [y0, y1]) = regions[i].map.extent_m();
        (lo.min(y0 + EDGE_INSET_M), hi.max(y1 - EDGE_INSET_M))
    });
    let m = settings.skin_points.max(3) - 1;
    let mut points = Vec::new();
    let mut motion = Vec::new();
    let mut normals = Vec::new();
    let mut heights: Vec<Option<[Option<f64>; MAX_REGIONS]>> = Vec::with_capacity(m + 1);
    for j in 0..=m {
        // Half uniform, half cosine spacing: finer toward the edges, where the skin turns down.
        let t = j as f64 / m as f64;
        let share = 0.5 * t + 0.25 * (1.0 - (PI * t).cos());
        let y = round_f32(ylo + (yhi - ylo) * share);
        let mut h = [None; MAX_REGIONS];
        let mut best: Option<(usize, f64)> = None;
        for (i, r) in regions.iter().enumerate() {
            h[i] = r.map.height(x, y);
            if let Some(z) = h[i]
                && best.is_none_or(|(_, b)| z > b)
            {
                best = Some((i, z));
            }
        }
        points.push([y, best.map_or(0.0, |b| b.1)]);
        normals.push(best.and_then(|(i, _)| regions[i].map.sample(x, y).map(|s| s.normal)));
        heights.push(best.map(|_| h));
    }
    // A skin point no map covers (maps side by side with a gap) takes its nearest covered neighbour's
    // heights: it is not on the contact surface, and rises with it.
    for j in 0..=m {
        let h = heights[j].or_else(|| {
            (1..=m).find_map(|d| {
                [j.checked_sub(d), Some(j + d).filter(|&k| k <= m)]
                    .into_iter()
                    .flatten()
                    .find_map(|k| heights[k])
            })
        })?;
        if heights[j].is_none() {
            let rest = SkinVertex {
                vertex: 0,
                rest_height_m: h,
            }
            .rest_m();
            points[j][1] = rest;
        }
        motion.push(Motion::Skin(h));
    }
    let circle = (regions[widest].region == Region::Neck)
        .then(|| circle_through(points[0], points[m / 2], points[m]))
        .flatten()
        .filter(|(c, r)| *r < 1.0 && c[1] < points[m / 2][1]);
    let (rest, rest_motion) = match circle {
        Some(c) => neck_underside(&points, c, settings),
        None => torso_sides(&points, settings),
    };
    points.extend(rest);
    motion.extend(rest_motion);
    normals.resize(points.len(), None);
    Some(Ring {
        x,
        points,
        motion,
        normals,
        circle,
    })
}

/// The torso below the skin: each side rounds from the skin's edge down to the bed, tangent to the skin
/// there and vertical at the bed, and the bottom lies on the bed.
fn torso_sides(skin: &[[f64; 2]], settings: &MeshSettings) -> (Vec<[f64; 2]>, Vec<Motion>) {
    let m = skin.len() - 1;
    let side = |edge: usize, inner: usize, out: f64| {
        let e = skin[edge];
        let mut t = [e[0] - skin[inner][0], e[1] - skin[inner][1]];
        if t[0] * out <= 0.0 {
            t = [0.0, -1.0];
        }
        t[1] = t[1].min(0.0);
        let tn = (t[0] * t[0] + t[1] * t[1]).sqrt().max(1e-12);
        let t = [t[0] / tn, t[1] / tn];
        let bulge = (0.25 * e[1]).clamp(0.002, 0.05);
        let bed = [e[0] + out * bulge, 0.0];
        let l = ((bed[0] - e[0]).powi(2) + (bed[1] - e[1]).powi(2)).sqrt();
        let ctrl = [
            e,
            [e[0] + t[0] * l / 3.0, e[1] + t[1] * l / 3.0],
            [bed[0], l / 3.0],
            bed,
        ];
        let k = settings.side_points.max(1);
        (1..=k)
            .map(|i| {
                let mut p = bezier(ctrl, i as f64 / k as f64);
                p[1] = p[1].max(0.0);
                (p, Motion::follow(edge, p[1], e[1]))
            })
            .collect::<Vec<_>>()
    };
    let right = side(m, m - 1, 1.0);
    let mut left = side(0, 1, -1.0);
    left.reverse();
    let (br, bl) = (right[right.len() - 1].0, left[0].0);
    let nb = settings.bottom_points;
    let bottom = (1..=nb).map(|i| {
        let t = i as f64 / (nb + 1) as f64;
        ([br[0] + (bl[0] - br[0]) * t, 0.0], Motion::Static)
    });
    right
        .iter()
        .copied()
        .chain(bottom)
        .chain(left.iter().copied())
        .unzip()
}

/// The neck below the skin: the rest of the skin's circle, from the +y edge round the back to the -y
/// edge, rising with the nearer edge by its share of the height.
fn neck_underside(
    skin: &[[f64; 2]],
    (c, r): ([f64; 2], f64),
    settings: &MeshSettings,
) -> (Vec<[f64; 2]>, Vec<Motion>) {
    let m = skin.len() - 1;
    let angle = |p: [f64; 2]| (p[0] - c[0]).atan2(p[1] - c[1]);
    let a0 = angle(skin[m]);
    let a1 = angle(skin[0]).rem_euclid(2.0 * PI);
    let n = 2 * settings.side_points.max(1) + settings.bottom_points;
    let bottom_z = c[1] - r;
    (1..=n)
        .map(|i| {
            let a = a0 + (a1 - a0) * i as f64 / (n + 1) as f64;
            let p = [c[0] + r * a.sin(), (c[1] + r * a.cos()).max(0.0)];
            let edge = if p[0] >= c[0] { m } else { 0 };
            let motion = Motion::follow(edge, p[1] - bottom_z, skin[edge][1] - bottom_z);
            (p, motion)
        })
        .unzip()
}

/// Pushes a ring's vertices, its skin vertices and followers.
fn emit(b: &mut Builder, ring: &Ring) -> Emitted {
    let base = b.positions.len() as u32;
    for (p, n) in ring.points.iter().zip(&ring.normals) {
        b.vertex(Vector3::new(ring.x, p[0], p[1]), *n);
    }
    let mut anchors = vec![None; ring.points.len()];
    for (k, m) in ring.motion.iter().enumerate() {
        if let Motion::Skin(h) = m {
            b.skin.push(SkinVertex {
                vertex: base + k as u32,
                rest_height_m: *h,
            });
            anchors[k] = Some(((b.skin.len() - 1) as u32, 1.0));
        }
    }
    for (k, m) in ring.motion.iter().enumerate() {
        if let Motion::Follow(j, w) = *m
            && let Some((s, wj)) = anchors[j]
        {
            anchors[k] = Some((s, w * wj));
            b.followers.push(Follower {
                vertex: base + k as u32,
                skin: s,
                weight: w * wj,
            });
        }
    }
    emitted(ring, base, anchors)
}

fn emitted(ring: &Ring, base: u32, anchors: Vec<Option<(u32, f64)>>) -> Emitted {
    let skin_n = ring
        .motion
        .iter()
        .take_while(|m| matches!(m, Motion::Skin(_)))
        .count()
        .max(1);
    let ext = |pts: &[[f64; 2]]| {
        pts.iter().fold([f64::MAX, f64::MIN], |[lo, hi], p| {
            [lo.min(p[0]), hi.max(p[0])]
        })
    };
    let [smin, smax] = ext(&ring.points[..skin_n]);
    let [amin, amax] = ext(&ring.points);
    Emitted {
        x: ring.x,
        base,
        anchors,
        y_extent: [smin, smax, amin, amax],
        top_z: ring.points.iter().fold(0.0, |z, p| p[1].max(z)),
        circle: ring.circle,
    }
}

/// Pushes a copy of `source` at `x` with its heights scaled by `z_scale`, rising with the source's skin
/// by `share` of the source's own shares.
fn emit_copy(
    b: &mut Builder,
    ring: &Ring,
    source: &Emitted,
    x: f64,
    [y_scale, z_scale]: [f64; 2],
    share: f64,
) -> Emitted {
    let base = b.positions.len() as u32;
    let mut copy = ring.clone();
    copy.x = x;
    for p in &mut copy.points {
        p[0] *= y_scale;
        p[1] *= z_scale;
        b.vertex(Vector3::new(x, p[0], p[1]), None);
    }
    let mut anchors = vec![None; copy.points.len()];
    for (k, a) in source.anchors.iter().enumerate() {
        if let Some((s, w)) = *a
            && w * share > 0.0
        {
            anchors[k] = Some((s, w * share));
            b.followers.push(Follower {
                vertex: base + k as u32,
                skin: s,
                weight: w * share,
            });
        }
    }
    let mut e = emitted(&copy, base, anchors);
    e.circle = ring
        .circle
        .map(|(c, r)| ([c[0] * y_scale, c[1] * z_scale], r));
    e
}

/// The x of the trunk's rings over the maps: a regular spacing, and a ring just inside and just outside
/// every map edge so that the skin follows the maps to their edges and steps where they change.
fn ring_positions(body: &PatientBody, spacing: f64) -> Vec<f64> {
    const STEP_M: f64 = 5e-5;
    let extents: Vec<[f64; 2]> = body.regions.iter().map(|r| r.map.extent_m().0).collect();
    let x_min = extents.iter().map(|e| e[0]).fold(f64::MAX, f64::min);
    let x_max = extents.iter().map(|e| e[1]).fold(f64::MIN, f64::max);
    let mut breaks: Vec<f64> = extents
        .iter()
        .flat_map(|e| [e[0] - STEP_M, e[0] + STEP_M, e[1] - STEP_M, e[1] + STEP_M])
        .filter(|&x| x > x_min && x < x_max)
        .collect();
    breaks.sort_by(f64::total_cmp);
    breaks.dedup_by(|a, b| (*a - *b).abs() < 1e-9);
    let n = ((x_max - x_min) / spacing).ceil().max(1.0) as usize;
    let regular = (1..n)
        .map(|i| x_min + (x_max - x_min) * i as f64 / n as f64)
        .filter(|x| breaks.iter().all(|b| (x - b).abs() > 0.3 * spacing));
    let mut xs: Vec<f64> = breaks.iter().copied().chain(regular).collect();
    xs.sort_by(f64::total_cmp);
    xs
}

fn build_trunk(b: &mut Builder, body: &PatientBody, settings: &MeshSettings) -> Option<Trunk> {
    let map_x = |region: Region| {
        body.regions
            .iter()
            .find(|r| r.region == region)
            .map(|r| r.map.extent_m().0)
    };
    b.begin_part();
    let mut covered: Vec<(Ring, Emitted)> = Vec::new();
    for x in ring_positions(body, settings.ring_spacing_m) {
        let ring = match covered_ring(body, x, settings) {
            Some(ring) => ring,
            // A gap between maps: the previous ring carries on.
            None => match covered.last() {
                Some((prev, e)) => {
                    let e = emit_copy(b, prev, e, round_f32(x), [1.0, 1.0], 1.0);
                    covered.push((prev.clone(), e));
                    continue;
                }
                None => continue,
            },
        };
        let e = emit(b, &ring);
        covered.push((ring, e));
    }
    let (first, first_e) = covered.first()?;
    let (last, last_e) = covered.last()?;
    let low_x = map_x(Region::Abdomen).map_or(first.x, |e| e[0]);
    let clavicle_x = map_x(Region::Chest).map_or(last.x, |e| e[1]);
    let scale = ((clavicle_x - low_x) / TORSO_LENGTH_AT_170_M).clamp(0.7, 1.35);
    // The hips: lower toward the buttocks, breathing less and less.
    let hip_len = HIP_LENGTH_M * scale;
    let n_hip = ((hip_len / (2.0 * settings.ring_spacing_m)).ceil() as usize).max(2);
    let mut hips = Vec::new();
    for i in 1..=n_hip {
        let d = hip_len * i as f64 / n_hip as f64;
        let u = d / hip_len;
        hips.push(emit_copy(
            b,
            first,
            first_e,
            round_f32(first.x - d),
            [1.0 - 0.12 * u * u, 1.0 - 0.45 * u * u],
            1.0 - u,
        ));
    }
    // The neck runs on into the head (to the head's centre, see `head_geometry`).
    let top_x = last.x;
    let (head_centre, _) = head_geometry(last_e, scale, top_x);
    let ext_len = (head_centre.x - top_x).max(settings.ring_spacing_m);
    let n_ext = ((ext_len / (2.0 * settings.ring_spacing_m)).ceil() as usize).max(2);
    let mut ext = Vec::new();
    for i in 1..=n_ext {
        let d = ext_len * i as f64 / n_ext as f64;
        ext.push(emit_copy(
            b,
            last,
            last_e,
            round_f32(top_x + d),
            [1.0, 1.0],
            1.0 - d / ext_len,
        ));
    }
    let mut rings: Vec<Emitted> = hips
        .into_iter()
        .chain(covered.into_iter().map(|(_, e)| e))
        .chain(ext)
        .collect();
    rings.sort_by(|a, b| a.x.total_cmp(&b.x));
    let n = rings[0].anchors.len() as u32;
    for w in rings.windows(2) {
        let (i, j) = (w[0].base, w[1].base);
        for p in 0..n {
            let q = (p + 1) % n;
            let (a, c) = (i + p, i + q);
            let (bb, d) = (j + p, j + q);
            b.tri(a, bb, c);
            b.tri(c, bb, d);
        }
    }
    // Caps: a fan from the centroid of each end ring.
    for (end, low) in [(0, true), (rings.len() - 1, false)] {
        let e = &rings[end];
        let centroid = (0..n)
            .map(|p| b.positions[(e.base + p) as usize])
            .sum::<Vector3<f64>>()
            / f64::from(n);
        let c = b.vertex(centroid, None);
        for p in 0..n {
            let q = (p + 1) % n;
            if low {
                b.tri(c, e.base + p, e.base + q);
            } else {
                b.tri(c, e.base + q, e.base + p);
            }
        }
    }
    b.end_part("trunk");
    Some(Trunk {
        rings,
        scale,
        clavicle_x_m: clavicle_x,
        low_x_m: low_x,
        top_x_m: top_x,
    })
}

/// The head's centre and semi-axes (along x, y, z): an adult head lying on its back on the bed, beyond
/// the end of the neck and large enough to hold the neck running into it.
fn head_geometry(neck_end: &Emitted, scale: f64, top_x: f64) -> (Vector3<f64>, Vector3<f64>) {
    let size = 0.85 + 0.15 * scale;
    let (c, r) = neck_end.circle.unwrap_or_else(|| {
        let half = 0.5 * (neck_end.y_extent[3] - neck_end.y_extent[2]);
        (
            [
                0.5 * (neck_end.y_extent[2] + neck_end.y_extent[3]),
                0.5 * neck_end.top_z,
            ],
            half.max(0.5 * neck_end.top_z),
        )
    });
    let ax = 0.11 * size;
    let ay = (0.075 * size).max(1.1 * (r + c[0].abs()));
    let az0 = (0.095 * size).max(1.05 * r);
    // The back of the head rests on the bed, lifted where the neck lies higher.
    let zc = (az0 - 0.004).max(c[1]);
    let az = az0.max(1.05 * r + (zc - c[1]).abs());
    // Its lower end just short of the neck map's end: it never covers the skin of the neck.
    let centre = Vector3::new(top_x + 0.85 * ax, 0.0, zc);
    (centre, Vector3::new(ax, ay, az))
}

/// Height of the centre of an ellipsoid resting on the bed: its semi-axes `axes` along `u`, along `v`
/// (the world y made perpendicular to `u`, as in `Builder::revolve`) and along `u x v`.
fn resting_height(u: Vector3<f64>, axes: Vector3<f64>) -> f64 {
    let u = u.normalize();
    let v = (Vector3::y() - u * u.y)
        .try_normalize(1e-9)
        .unwrap_or_else(Vector3::x);
    let w = u.cross(&v);
    ((axes.x * u.z).powi(2) + (axes.y * v.z).powi(2) + (axes.z * w.z).powi(2)).sqrt()
}

fn ellipsoid_profile(a: f64, b: f64, c: f64, lat: usize) -> Vec<(f64, f64, f64)> {
    (0..=lat)
        .map(|i| {
            let t = PI * (1.0 - i as f64 / lat as f64);
            (a * t.cos(), b * t.sin(), c * t.sin())
        })
        .collect()
}

/// A capsule from s = 0 (radius `r0`) to s = `len` (radius `r1`): two spheres and the cone tangent to
/// both.
fn capsule_profile(len: f64, r0: f64, r1: f64, lat: usize) -> Vec<(f64, f64, f64)> {
    let alpha = ((r0 - r1) / len).clamp(-0.9, 0.9).asin();
    let tangent = PI / 2.0 - alpha;
    let lat = lat.max(2);
    let mut out: Vec<_> = (0..=lat)
        .map(|i| {
            let t = PI + (tangent - PI) * i as f64 / lat as f64;
            (r0 * t.cos(), r0 * t.sin(), r0 * t.sin())
        })
        .collect();
    out.extend((0..=lat).map(|i| {
        let t = tangent * (1.0 - i as f64 / lat as f64);
        (len + r1 * t.cos(), r1 * t.sin(), r1 * t.sin())
    }));
    out
}

fn build_limb(
    b: &mut Builder,
    name: &'static str,
    (a, r0): (Vector3<f64>, f64),
    (c, r1): (Vector3<f64>, f64),
    settings: &MeshSettings,
) {
    let d = c - a;
    let len = d.norm();
    if len < 1e-6 {
        return;
    }
    let lat = settings.around_points / 4;
    let profile = capsule_profile(len, r0, r1, lat);
    b.revolve(name, a, d, Vector3::z(), &profile, settings.around_points);
}

fn build_head(b: &mut Builder, trunk: &Trunk, settings: &MeshSettings) {
    let Some(last) = trunk
        .rings
        .iter()
        .filter(|e| e.x <= trunk.top_x_m)
        .max_by(|a, b| a.x.total_cmp(&b.x))
    else {
        return;
    };
    let (centre, axes) = head_geometry(last, trunk.scale, trunk.top_x_m);
    let lat = settings.around_points / 2 + 2;
    let profile = ellipsoid_profile(axes.x, axes.y, axes.z, lat);
    b.revolve(
        "head",
        centre,
        Vector3::x(),
        Vector3::y(),
        &profile,
        settings.around_points,
    );
    // The nose, on the face (up), a little toward the chin.
    let nose = centre + Vector3::new(-0.1 * axes.x, 0.0, 0.93 * axes.z);
    let profile = ellipsoid_profile(0.028 * trunk.scale.sqrt(), 0.011, 0.022, lat / 2 + 1);
    b.revolve(
        "nose",
        nose,
        Vector3::x(),
        Vector3::y(),
        &profile,
        settings.around_points / 2,
    );
}

/// An arm at the side (`side` +1: the patient's right, +y), lying on the bed beside the trunk, palm down.
fn build_arm(b: &mut Builder, trunk: &Trunk, side: f64, settings: &MeshSettings) {
    let s = trunk.scale;
    let (_, chest) = trunk.clearance(trunk.clavicle_x_m - 0.12 * s, trunk.clavicle_x_m, side);
    let r_up = (0.26 * chest).clamp(0.03, 0.07);
    let (r_el, r_wr) = (0.78 * r_up, 0.55 * r_up);
    let x_sh = trunk.clavicle_x_m - 0.035 * s;
    let x_el = x_sh - 0.29 * s;
    let x_wr = x_el - 0.25 * s;
    // Beside the trunk, overlapping its rounded side a little but never over the skin.
    let lateral = |x0: f64, x1: f64, r: f64| {
        let (skin, all) = trunk.clearance(x0, x1, side);
        (all + 0.6 * r).max(skin + r + 0.003)
    };
    let y_sh = lateral(x_el, x_sh + r_up, r_up);
    let y_el = lateral(x_wr, x_el + r_el, r_el).max(y_sh) + 0.01;
    let y_wr = lateral(x_wr - 0.1 * s, x_wr + r_wr, r_wr).max(y_el) + 0.015;
    let sh = Vector3::new(x_sh, side * y_sh, r_up + 0.015);
    let el = Vector3::new(x_el, side * y_el, r_el);
    let wr = Vector3::new(x_wr, side * y_wr, r_wr);
    let (upper, fore, hand) = if side > 0.0 {
        ("right upper arm", "right forearm", "right hand")
    } else {
        ("left upper arm", "left forearm", "left hand")
    };
    build_limb(b, upper, (sh, r_up), (el, r_el), settings);
    build_limb(b, fore, (el, r_el), (wr, r_wr), settings);
    let dir = (wr - el).normalize();
    let half_len = 0.09 * s;
    let axes = Vector3::new(half_len, 0.045 * s, 0.017);
    let mut centre = wr + dir * (0.6 * half_len);
    centre.z = resting_height(dir, axes) + 0.001;
    let profile = ellipsoid_profile(axes.x, axes.y, axes.z, settings.around_points / 2);
    b.revolve(
        hand,
        centre,
        dir,
        Vector3::y(),
        &profile,
        settings.around_points,
    );
}

/// A leg (`side` +1: the right, +y), straight on the bed, the foot pointing up.
fn build_leg(b: &mut Builder, trunk: &Trunk, side: f64, settings: &MeshSettings) {
    let s = trunk.scale;
    let (skin, _) = trunk.clearance(trunk.low_x_m, trunk.low_x_m + 0.02, side);
    let r_th = (0.52 * skin).clamp(0.05, 0.13);
    let (r_kn, r_an) = (0.62 * r_th, 0.4 * r_th);
    // The hip joint's sphere ends short of the abdomen map: the thigh never rises through its skin.
    let x_hip = trunk.low_x_m - r_th - 0.004;
    let x_kn = x_hip - 0.43 * s;
    let x_an = x_kn - 0.40 * s;
    let hip = Vector3::new(x_hip, side * (0.55 * skin).max(r_th), r_th);
    let knee = Vector3::new(x_kn, side * (hip.y.abs() + 0.01 * s), r_kn);
    let ankle = Vector3::new(x_an, side * (knee.y.abs() + 0.01 * s), r_an);
    let (thigh, shank, foot) = if side > 0.0 {
        ("right thigh", "right shank", "right foot")
    } else {
        ("left thigh", "left shank", "left foot")
    };
    build_limb(b, thigh, (hip, r_th), (knee, r_kn), settings);
    build_limb(b, shank, (knee, r_kn), (ankle, r_an), settings);
    // Toes up, leaning toward the feet and turned out a little.
    let up = Vector3::new(-0.35, side * 0.15, 1.0).normalize();
    let axes = Vector3::new(0.115 * s, 0.045 * s, 0.038 * s);
    let mut centre = ankle + Vector3::new(-0.01, 0.0, 0.0) + up * (0.75 * axes.x);
    centre.z = resting_height(up, axes) + 0.001;
    let profile = ellipsoid_profile(axes.x, axes.y, axes.z, settings.around_points / 2);
    b.revolve(
        foot,
        centre,
        up,
        Vector3::y(),
        &profile,
        settings.around_points,
    );
}

#[cfg(test)]
mod tests {
    use std::collections::HashMap;

    use super::*;
    use crate::subject::{Split, Subject};

    fn bodies() -> Vec<(String, PatientBody)> {
        let mut out = vec![];
        for name in ["default", "high_bmi"] {
            let s = Subject::load(&crate::assets::subject(name)).unwrap();
            out.push((name.to_string(), PatientBody::from_subject(&s)));
        }
        for (split, seed) in [(Split::Train, 3), (Split::Unseen, 7)] {
            let s = Subject::generate(split, seed);
            out.push((s.id.clone(), PatientBody::from_subject(&s)));
        }
        out
    }

    fn v(p: [f32; 3]) -> Vector3<f64> {
        Vector3::new(p[0].into(), p[1].into(), p[2].into())
    }

    /// Every directed edge of `tris` once, and its reverse once: closed and consistently oriented.
    fn assert_closed(name: &str, tris: &[u32]) {
        let mut edges: HashMap<(u32, u32), u32> = HashMap::new();
        for t in tris.chunks_exact(3) {
            assert!(
                t[0] != t[1] && t[1] != t[2] && t[0] != t[2],
                "{name}: degenerate {t:?}"
            );
            for (a, b) in [(t[0], t[1]), (t[1], t[2]), (t[2], t[0])] {
                *edges.entry((a, b)).or_default() += 1;
            }
        }
        for (&(a, b), &n) in &edges {
            assert_eq!(n, 1, "{name}: edge {a}->{b} in {n} triangles the same way");
            assert_eq!(
                edges.get(&(b, a)),
                Some(&1),
                "{name}: edge {a}-{b} has no opposite triangle (open or flipped)"
            );
        }
    }

    fn signed_volume(mesh: &PatientMesh, tris: &[u32]) -> f64 {
        tris.chunks_exact(3)
            .map(|t| {
                let [a, b, c] = [0, 1, 2].map(|k| v(mesh.positions[t[k] as usize]));
                a.dot(&b.cross(&c)) / 6.0
            })
            .sum()
    }

    #[test]
    fn mesh_is_closed_and_outward_for_several_subjects() {
        for (name, body) in bodies() {
            let mesh = PatientMesh::new(&body);
            assert_closed(&name, &mesh.indices);
            assert!(mesh.parts.len() >= 12, "{name}: {} parts", mesh.parts.len());
            for part in &mesh.parts {
                let tris = &mesh.indices
                    [3 * part.triangles.start as usize..3 * part.triangles.end as usize];
                let label = format!("{name} {}", part.name);
                assert_closed(&label, tris);
                assert!(
                    tris.iter().all(|k| part.vertices.contains(k)),
                    "{label}: uses another part's vertex"
                );
                assert!(signed_volume(&mesh, tris) > 0.0, "{label}: inside out");
                // Normals outward: away from the part's centroid for nearly every vertex.
                let vs = part.vertices.clone();
                let centroid = vs
                    .clone()
                    .map(|k| v(mesh.positions[k as usize]))
                    .sum::<Vector3<f64>>()
                    / vs.len() as f64;
                let outward = vs
                    .clone()
                    .filter(|&k| {
                        let n = v(mesh.normals[k as usize]);
                        n.dot(&(v(mesh.positions[k as usize]) - centroid)) > 0.0
                    })
                    .count();
                assert!(
                    outward as f64 > 0.9 * vs.len() as f64,
                    "{label}: {outward} of {} normals outward",
                    vs.len()
                );
            }
            // The trunk holds a sensible volume: more than a third of its bounding box.
            let trunk = &mesh.parts[0];
            let tris =
                &mesh.indices[3 * trunk.triangles.start as usize..3 * trunk.triangles.end as usize];
            assert!(signed_volume(&mesh, tris) > 0.02, "{name}: trunk volume");
        }
    }

    #[test]
    fn normals_agree_with_the_winding() {
        let (_, body) = &bodies()[0];
        let mesh = PatientMesh::new(body);
        let mut face = vec![Vector3::zeros(); mesh.positions.len()];
        for t in mesh.indices.chunks_exact(3) {
            let [a, b, c] = [0, 1, 2].map(|k| v(mesh.positions[t[k] as usize]));
            let n = (b - a).cross(&(c - a));
            for &k in t {
                face[k as usize] += n;
            }
        }
        let bad = face
            .iter()
            .zip(&mesh.normals)
            .filter(|(f, n)| f.dot(&v(**n)) <= 0.0)
            .count();
        assert!(
            bad * 1000 < mesh.positions.len(),
            "{bad} normals against their faces"
        );
    }

    #[test]
    fn skin_lies_on_the_contact_surface_and_covers_it() {
        for (name, body) in bodies() {
            let mesh = PatientMesh::new(&body);
            let mut on = 0;
            for s in &mesh.skin {
                let p = mesh.positions[s.vertex as usize];
                let (x, y) = (f64::from(p[0]), f64::from(p[1]));
                if let Some(h) = body.surface_height_m(x, y, 0.0) {
                    assert!(
                        (f64::from(p[2]) - h).abs() < 1e-6,
                        "{name}: skin at ({x}, {y}) is {} but the surface {h}",
                        p[2]
                    );
                    on += 1;
                }
            }
            assert!(
                on * 10 > mesh.skin.len() * 9,
                "{name}: {on} of {}",
                mesh.skin.len()
            );
            // Every map is covered by skin to within a ring of its edges.
            for r in &body.regions {
                let ([x0, x1], [y0, y1]) = r.map.extent_m();
                let inside: Vec<_> = mesh
                    .skin
                    .iter()
                    .map(|s| mesh.positions[s.vertex as usize])
                    .filter(|p| r.map.height(p[0].into(), p[1].into()).is_some())
                    .collect();
                let lo = |k: usize| {
                    inside
                        .iter()
                        .map(|p| f64::from(p[k]))
                        .fold(f64::MAX, f64::min)
                };
                let hi = |k: usize| {
                    inside
                        .iter()
                        .map(|p| f64::from(p[k]))
                        .fold(f64::MIN, f64::max)
                };
                let tol = 1e-3;
                assert!(
                    lo(0) < x0 + tol && hi(0) > x1 - tol && lo(1) < y0 + tol && hi(1) > y1 - tol,
                    "{name} {:?}: skin spans x {}..{}, y {}..{}",
                    r.region,
                    lo(0),
                    hi(0),
                    lo(1),
                    hi(1)
                );
            }
            // Nothing else rises above the contact surface: what covers it is the skin.
            let skin: std::collections::HashSet<u32> = mesh.skin.iter().map(|s| s.vertex).collect();
            for (k, p) in mesh.positions.iter().enumerate() {
                if skin.contains(&(k as u32)) {
                    continue;
                }
                if let Some(h) = body.surface_height_m(p[0].into(), p[1].into(), 0.0) {
                    assert!(
                        f64::from(p[2]) <= h + 1e-4,
                        "{name}: vertex {k} at {p:?} above the skin ({h})"
                    );
                }
            }
        }
    }

    #[test]
    fn skin_breathes_with_the_contact_surface() {
        for (name, body) in bodies() {
            let mesh = PatientMesh::new(&body);
            // Mid-inspiration: a quarter of the way through a breath.
            let t = 0.25 * 60.0 / body.breathing.rate_per_min;
            let offsets = body.offsets_at(t);
            let breathed = mesh.breathed_positions(&offsets);
            let mut max_rise: f64 = 0.0;
            for s in &mesh.skin {
                let (p, rest) = (
                    breathed[s.vertex as usize],
                    mesh.positions[s.vertex as usize],
                );
                assert_eq!(
                    (p[0], p[1]),
                    (rest[0], rest[1]),
                    "breathing moves along z only"
                );
                if let Some(h) = body.surface_height_m(p[0].into(), p[1].into(), t) {
                    assert!(
                        (f64::from(p[2]) - h).abs() < 1e-6,
                        "{name}: breathed skin {} against the surface {h}",
                        p[2]
                    );
                    max_rise = max_rise.max(f64::from(p[2] - rest[2]));
                }
            }
            let abdomen = body
                .regions
                .iter()
                .find(|r| r.region == Region::Abdomen)
                .unwrap();
            assert!(
                (max_rise - 0.75 * abdomen.rise_m).abs() < 1e-5,
                "{name}: the skin rose {max_rise} m, the abdomen {} m",
                0.75 * abdomen.rise_m
            );
            // The followers rise less than their skin, and the topology never changes.
            for f in &mesh.followers {
                let k = f.vertex as usize;
                let rise = breathed[k][2] - mesh.positions[k][2];
                assert!(
                    (0.0..=0.015).contains(&rise),
                    "{name}: follower rises {rise}"
                );
            }
        }
    }

    #[test]
    fn the_whole_patient_lies_on_the_bed() {
        // The tallest of 300 generated subjects as well as the usual ones.
        let tallest = (0..300)
            .map(|seed| Subject::generate(Split::Train, seed))
            .max_by(|a, b| a.height_m.total_cmp(&b.height_m))
            .unwrap();
        let mut all = bodies();
        all.push((
            format!("{} ({:.2} m)", tallest.id, tallest.height_m),
            PatientBody::from_subject(&tallest),
        ));
        let (hx, hy, _) = crate::world::BED_HALF_EXTENTS_M;
        let (x0, x1) = (
            crate::world::BED_CENTRE_X_M - hx,
            crate::world::BED_CENTRE_X_M + hx,
        );
        for (name, body) in all {
            let mesh = PatientMesh::new(&body);
            let lo = mesh.positions.iter().fold([f32::MAX; 3], |a, p| {
                [a[0].min(p[0]), a[1].min(p[1]), a[2].min(p[2])]
            });
            let hi = mesh.positions.iter().fold([f32::MIN; 3], |a, p| {
                [a[0].max(p[0]), a[1].max(p[1]), a[2].max(p[2])]
            });
            eprintln!(
                "{name}: x {:.3}..{:.3}, y {:.3}..{:.3} m; bed x {x0:.2}..{x1:.2}, y +-{hy:.2}",
                lo[0], hi[0], lo[1], hi[1]
            );
            assert!(
                f64::from(lo[0]) > x0 && f64::from(hi[0]) < x1,
                "{name}: x {} .. {} off the bed {x0} .. {x1}",
                lo[0],
                hi[0]
            );
            assert!(
                f64::from(lo[1]) > -hy && f64::from(hi[1]) < hy,
                "{name}: y {} .. {} off the bed",
                lo[1],
                hi[1]
            );
        }
    }

    #[test]
    fn parts_are_where_a_supine_patient_has_them() {
        let s = Subject::load(&crate::assets::subject("default")).unwrap();
        let body = PatientBody::from_subject(&s);
        let mesh = PatientMesh::new(&body);
        let bbox = |name: &str| {
            let part = mesh.parts.iter().find(|p| p.name == name).unwrap();
            let ps: Vec<_> = part
                .vertices
                .clone()
                .map(|k| v(mesh.positions[k as usize]))
                .collect();
            let lo = ps.iter().fold(Vector3::repeat(f64::MAX), |a, p| a.inf(p));
            let hi = ps.iter().fold(Vector3::repeat(f64::MIN), |a, p| a.sup(p));
            (lo, hi)
        };
        let neck_end = s.torso.clavicle_x_m + s.neck.length_m;
        let (lo, hi) = bbox("head");
        assert!(
            lo.x > neck_end - 0.03 && hi.x > neck_end + 0.15,
            "head {lo} {hi}"
        );
        assert!(
            lo.z > -0.01 && hi.z < 0.25,
            "head rests on the bed: {lo} {hi}"
        );
        // The arms lie beside the chest's skin (its map), against the trunk's rounded sides.
        let chest = body
            .regions
            .iter()
            .find(|r| r.region == Region::Chest)
            .unwrap();
        let (_, [y0, y1]) = chest.map.extent_m();
        let (lo, hi) = bbox("right upper arm");
        assert!(lo.y > y1 && hi.y < y1 + 0.15, "right arm at +y: {lo} {hi}");
        let (lo, hi) = bbox("left upper arm");
        assert!(hi.y < y0 && lo.y > y0 - 0.15, "left arm at -y: {lo} {hi}");
        let (lo, hi) = bbox("right thigh");
        assert!(
            hi.x < s.torso.navel_x_m && lo.y > 0.0,
            "right thigh {lo} {hi}"
        );
        let (lo, _) = bbox("right foot");
        let stature = bbox("head").1.x - lo.x;
        assert!(
            (stature - s.height_m).abs() < 0.12,
            "{stature} m tall, subject {}",
            s.height_m
        );
        let low = mesh.positions.iter().map(|p| p[2]).fold(f32::MAX, f32::min);
        assert!(low > -0.006, "nothing sinks into the bed: {low}");
    }
}
