//! The reconstruction in the 3-D view: the structure's surface voxels as reconstructed (the
//! structure's colour, shaded by the compounded grey level) and the true surface not imaged yet (small
//! grey points: what is left to scan), rebuilt whenever the worker publishes. While it is shown the
//! skin turns translucent, so that the organ under it can be seen.

use std::sync::Arc;

use bevy::asset::RenderAssetUsages;
use bevy::mesh::{Indices, PrimitiveTopology};
use bevy::prelude::*;
use nalgebra::Vector3;
use sono_scan::reconstruct::ReconstructionCloud;
use sono_scan::task::Task;

use crate::panels::UiState;
use crate::reconstruction::Published;
use crate::scene::{CurrentView, PatientSkin, to_bevy};

/// The colour of a task's structure in the view (linear RGB).
pub fn structure_colour(task: Option<Task>) -> [f32; 3] {
    match task {
        Some(Task::Carotid) => [0.85, 0.12, 0.12],
        _ => [0.72, 0.33, 0.18],
    }
}

/// The colour of the true surface not imaged yet.
pub const UNIMAGED_COLOUR: [f32; 3] = [0.55, 0.6, 0.7];

/// The side of a reconstructed voxel's cube and of an unimaged point's tile, in voxels.
const SURFACE_SIDE: f32 = 0.9;
const UNIMAGED_SIDE: f32 = 0.6;

/// Brightness of a cube's faces (+x, -x, +y, -y, +z, -z in Bevy's frame, +y up): light from above.
/// The bottom face (-y) is left out: the view looks down on the patient, and a software rasteriser
/// pays for every triangle.
const FACE_SHADE: [f32; 6] = [0.8, 0.7, 1.0, 0.0, 0.75, 0.65];
/// The top face alone (an unimaged point's tile, seen from above).
const TOP_ONLY: [f32; 6] = [0.0, 0.0, 1.0, 0.0, 0.0, 0.0];

/// Vertices and indices of cubes, each face flat-coloured.
#[derive(Default)]
struct Cubes {
    positions: Vec<[f32; 3]>,
    colours: Vec<[f32; 4]>,
    indices: Vec<u32>,
}

impl Cubes {
    /// A cube's faces of non-zero `shades` (each face's brightness).
    fn push(&mut self, centre: Vec3, side: f32, colour: [f32; 3], shades: &[f32; 6]) {
        let h = side / 2.0;
        for (face, shade) in shades.iter().enumerate().filter(|(_, s)| **s > 0.0) {
            let axis = face / 2;
            let sign = if face % 2 == 0 { 1.0 } else { -1.0 };
            let (u, v) = ((axis + 1) % 3, (axis + 2) % 3);
            let base = self.positions.len() as u32;
            for (a, b) in [(-1.0, -1.0), (1.0, -1.0), (1.0, 1.0), (-1.0, 1.0)] {
                let mut p = [0.0f32; 3];
                p[axis] = sign * h;
                p[u] = a * h;
                p[v] = b * h;
                self.positions.push((centre + Vec3::from(p)).into());
                let c = colour.map(|c| c * shade);
                self.colours.push([c[0], c[1], c[2], 1.0]);
            }
            // Counter-clockwise seen from outside.
            if sign > 0.0 {
                self.indices
                    .extend([base, base + 1, base + 2, base, base + 2, base + 3]);
            } else {
                self.indices
                    .extend([base, base + 2, base + 1, base, base + 3, base + 2]);
            }
        }
    }
}

/// The mesh of `cloud` in Bevy's frame: a cube per surface voxel (five faces) and a tile per unimaged
/// point. `None` when there is nothing to draw.
pub fn cloud_mesh(cloud: &ReconstructionCloud) -> Option<Mesh> {
    if cloud.surface.is_empty() && cloud.unimaged.is_empty() {
        return None;
    }
    let voxel = cloud.voxel_m as f32;
    let tint = structure_colour(cloud.task);
    let at = |p: &[f32; 3]| {
        to_bevy(&Vector3::new(
            f64::from(p[0]),
            f64::from(p[1]),
            f64::from(p[2]),
        ))
    };
    let mut cubes = Cubes::default();
    for (p, grey) in &cloud.surface {
        // Brighter where the tissue echoes more: the image's texture on the organ.
        let shade = 0.55 + 0.45 * f32::from(*grey) / 255.0;
        cubes.push(
            at(p),
            SURFACE_SIDE * voxel,
            tint.map(|c| c * shade),
            &FACE_SHADE,
        );
    }
    for p in &cloud.unimaged {
        cubes.push(at(p), UNIMAGED_SIDE * voxel, UNIMAGED_COLOUR, &TOP_ONLY);
    }
    Some(
        Mesh::new(
            PrimitiveTopology::TriangleList,
            RenderAssetUsages::RENDER_WORLD,
        )
        .with_inserted_attribute(Mesh::ATTRIBUTE_POSITION, cubes.positions)
        .with_inserted_attribute(Mesh::ATTRIBUTE_COLOR, cubes.colours)
        .with_inserted_indices(Indices::U32(cubes.indices)),
    )
}

/// The skin's opacity while the reconstruction is shown.
pub const SKIN_ALPHA_SHOWING: f32 = 0.3;

#[derive(Component)]
struct CloudMesh;

/// What the view draws now.
#[derive(Resource, Default)]
struct CloudState {
    shown: Option<Arc<Published>>,
    material: Option<Handle<StandardMaterial>>,
}

#[derive(Debug)]
pub struct CloudPlugin;

impl Plugin for CloudPlugin {
    fn build(&self, app: &mut App) {
        app.init_resource::<CloudState>()
            .add_systems(Update, sync_cloud);
    }
}

#[allow(
    clippy::too_many_arguments,
    reason = "a Bevy system names what it reads"
)]
fn sync_cloud(
    mut commands: Commands,
    view: Res<CurrentView>,
    ui: Res<UiState>,
    mut state: ResMut<CloudState>,
    mut meshes: ResMut<Assets<Mesh>>,
    mut materials: ResMut<Assets<StandardMaterial>>,
    clouds: Query<Entity, With<CloudMesh>>,
    skins: Query<&MeshMaterial3d<StandardMaterial>, With<PatientSkin>>,
) {
    let wanted = view
        .0
        .reconstruction
        .clone()
        .filter(|_| ui.show_reconstruction);
    let same = match (&wanted, &state.shown) {
        (Some(a), Some(b)) => Arc::ptr_eq(a, b),
        (None, None) => true,
        _ => false,
    };
    if !same {
        for e in &clouds {
            commands.entity(e).despawn();
        }
        if let Some(mesh) = wanted.as_ref().and_then(|p| cloud_mesh(&p.cloud)) {
            let material = state
                .material
                .get_or_insert_with(|| {
                    materials.add(StandardMaterial {
                        base_color: Color::WHITE,
                        unlit: true,
                        ..default()
                    })
                })
                .clone();
            commands.spawn((
                Mesh3d(meshes.add(mesh)),
                MeshMaterial3d(material),
                Transform::default(),
                CloudMesh,
            ));
        }
        state.shown = wanted.clone();
    }
    // Checked every frame: the skin is spawned (and respawned with a new subject) by the scene.
    let translucent = wanted.is_some();
    let alpha_mode = if translucent {
        AlphaMode::Blend
    } else {
        AlphaMode::Opaque
    };
    for handle in &skins {
        if materials
            .get(&handle.0)
            .is_some_and(|m| m.alpha_mode != alpha_mode)
            && let Some(mut m) = materials.get_mut(&handle.0)
        {
            m.base_color
                .set_alpha(if translucent { SKIN_ALPHA_SHOWING } else { 1.0 });
            m.alpha_mode = alpha_mode;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_cloud_gives_a_cube_per_point_in_the_structures_colour() {
        assert!(cloud_mesh(&ReconstructionCloud::default()).is_none());
        let cloud = ReconstructionCloud {
            task: Some(Task::Liver),
            voxel_m: 0.003,
            surface: vec![([0.5, 0.1, 0.2], 255), ([0.5, 0.1, 0.203], 0)],
            unimaged: vec![[0.6, 0.0, 0.2]],
            ..ReconstructionCloud::default()
        };
        let mesh = cloud_mesh(&cloud).unwrap();
        // Two cubes of five faces, one tile.
        assert_eq!(mesh.count_vertices(), 2 * 20 + 4);
        assert_eq!(mesh.indices().unwrap().len(), 2 * 30 + 6);
        let Some(bevy::mesh::VertexAttributeValues::Float32x3(pos)) =
            mesh.attribute(Mesh::ATTRIBUTE_POSITION)
        else {
            panic!("positions");
        };
        // The first cube sits at the point (Bevy's frame: world z up is Bevy's y) and is 0.9 voxel
        // wide.
        let first = &pos[..20];
        let (lo, hi) = first.iter().fold((Vec3::MAX, Vec3::MIN), |(lo, hi), p| {
            (lo.min(Vec3::from(*p)), hi.max(Vec3::from(*p)))
        });
        let centre = (lo + hi) / 2.0;
        assert!(
            (centre - Vec3::new(0.5, 0.2, -0.1)).length() < 1e-6,
            "{centre}"
        );
        let width = hi.x - lo.x;
        assert!((width - 0.0027).abs() < 1e-6, "{width}");
        let Some(bevy::mesh::VertexAttributeValues::Float32x4(col)) =
            mesh.attribute(Mesh::ATTRIBUTE_COLOR)
        else {
            panic!("colours");
        };
        // The top face (the third) of the bright voxel: the liver's colour; the dark voxel's is
        // darker; the unimaged point's tile is grey.
        let liver = structure_colour(Some(Task::Liver));
        let top = 2 * 4;
        assert!((col[top][0] - liver[0]).abs() < 1e-6 && (col[top][2] - liver[2]).abs() < 1e-6);
        assert!(col[20 + top][0] < 0.6 * col[top][0]);
        assert!((col[40][1] - UNIMAGED_COLOUR[1]).abs() < 1e-6);
    }
}
