//! The 3-D scene: bed, the patient as one closed body whose skin is the contact surface and breathes
//! with it ([`sono_sim::patient::mesh`]), the arm and probe as primitives from the URDF's kinematic
//! chain, the probe marker, the contact force as an arrow, the driving policy's plan and what it
//! planned on the body (the scan region's outline, its landmarks and starts), the trainer's ghost (the
//! expert's probe, translucent, and its path), and an orbit camera with presets.
//! World frame z-up (the simulation's) is drawn in Bevy's y-up by one fixed rotation.

use std::sync::Arc;

use bevy::asset::RenderAssetUsages;
use bevy::mesh::{Indices, PrimitiveTopology};
use bevy::prelude::*;
use nalgebra::{Isometry3, Point3, Vector3};
use sono_imaging::raster::Solid;
use sono_sim::patient::body::{PatientBody, RegionOffsets};
use sono_sim::patient::mesh::PatientMesh;
use sono_sim::world::{BED_CENTRE_X_M, BED_HALF_EXTENTS_M};

use crate::view::View;

/// Newtons per metre of the force arrow.
pub const ARROW_M_PER_N: f64 = 0.02;

/// Sim world (z up) to Bevy (y up): (x, y, z) -> (x, z, -y).
pub fn to_bevy(p: &Vector3<f64>) -> Vec3 {
    Vec3::new(p.x as f32, p.z as f32, -p.y as f32)
}

fn frame_rotation() -> Quat {
    Quat::from_rotation_x(-std::f32::consts::FRAC_PI_2)
}

pub fn iso_to_transform(iso: &Isometry3<f64>) -> Transform {
    let q = iso.rotation.quaternion();
    let r = Quat::from_xyzw(q.i as f32, q.j as f32, q.k as f32, q.w as f32);
    Transform {
        translation: to_bevy(&iso.translation.vector),
        rotation: frame_rotation() * r,
        scale: Vec3::ONE,
    }
}

/// Orbit camera presets.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum CameraPreset {
    Overview,
    OverTheShoulder,
    ProbeCloseUp,
}

impl CameraPreset {
    pub const ALL: [CameraPreset; 3] = [
        CameraPreset::Overview,
        CameraPreset::OverTheShoulder,
        CameraPreset::ProbeCloseUp,
    ];
    pub fn label(self) -> &'static str {
        match self {
            CameraPreset::Overview => "overview",
            CameraPreset::OverTheShoulder => "over the shoulder",
            CameraPreset::ProbeCloseUp => "probe close-up",
        }
    }
}

/// The orbit camera: it looks at `focus` from `distance` at `yaw`/`pitch` (Bevy frame).
#[derive(Component, Debug, Clone, Copy)]
pub struct OrbitCamera {
    pub preset: CameraPreset,
    pub yaw: f32,
    pub pitch: f32,
    pub distance: f32,
}

impl OrbitCamera {
    pub fn preset(preset: CameraPreset) -> Self {
        let (yaw, pitch, distance) = match preset {
            CameraPreset::Overview => (-0.9, 0.55, 2.2),
            CameraPreset::OverTheShoulder => (0.35, 0.75, 0.9),
            CameraPreset::ProbeCloseUp => (-0.6, 0.35, 0.35),
        };
        Self {
            preset,
            yaw,
            pitch,
            distance,
        }
    }

    pub fn transform(&self, focus: Vec3) -> Transform {
        let dir = Vec3::new(
            self.pitch.cos() * self.yaw.sin(),
            self.pitch.sin(),
            self.pitch.cos() * self.yaw.cos(),
        );
        Transform::from_translation(focus + dir * self.distance).looking_at(focus, Vec3::Y)
    }
}

/// The world camera (the egui camera is separate).
#[derive(Debug, Component)]
pub struct WorldCamera;

/// The image the world camera renders into, shown by the central panel at `size_px` (the panel's size
/// times the render scale). Rendering the 3-D view into an image lets its resolution follow
/// [`RenderScale`] without touching the panels.
#[derive(Resource, Debug)]
pub struct SceneTarget {
    pub image: Handle<Image>,
    pub size_px: UVec2,
    pub egui_id: Option<bevy_egui::egui::TextureId>,
}

impl SceneTarget {
    pub fn image(size: UVec2) -> Image {
        use bevy::render::render_resource::{
            Extent3d, TextureDescriptor, TextureDimension, TextureFormat, TextureUsages,
        };
        let size = Extent3d {
            width: size.x.max(1),
            height: size.y.max(1),
            depth_or_array_layers: 1,
        };
        let mut image = Image {
            texture_descriptor: TextureDescriptor {
                label: Some("scene"),
                size,
                dimension: TextureDimension::D2,
                format: TextureFormat::Bgra8UnormSrgb,
                mip_level_count: 1,
                sample_count: 1,
                usage: TextureUsages::TEXTURE_BINDING
                    | TextureUsages::COPY_DST
                    | TextureUsages::RENDER_ATTACHMENT,
                view_formats: &[],
            },
            ..default()
        };
        image.resize(size);
        image
    }
}

/// How often the 3-D view renders (Hz): `None` every frame. On a software rasteriser it renders at
/// [`SOFTWARE_SCENE_RATE_HZ`], so that the panels (the ultrasound above all) keep their frame rate.
#[derive(Resource, Debug, Clone, Copy, Default)]
pub struct SceneRate {
    pub max_hz: Option<f64>,
    last_s: f64,
}

pub const SOFTWARE_SCENE_RATE_HZ: f64 = 8.0;

impl SceneRate {
    pub fn new(max_hz: Option<f64>) -> Self {
        Self {
            max_hz,
            last_s: f64::NEG_INFINITY,
        }
    }

    /// Whether the view renders this frame (at wall time `now_s`).
    pub fn due(&mut self, now_s: f64) -> bool {
        match self.max_hz {
            Some(hz) if now_s - self.last_s < 1.0 / hz => false,
            _ => {
                self.last_s = now_s;
                true
            }
        }
    }
}

/// `Update`: the world camera renders only when due.
fn throttle_scene(
    time: Res<Time<Real>>,
    mut rate: ResMut<SceneRate>,
    mut cams: Query<&mut Camera, With<WorldCamera>>,
) {
    let due = rate.due(time.elapsed_secs_f64());
    for mut c in &mut cams {
        c.is_active = due;
    }
}

/// Pixels of the 3-D view per pixel of its panel. `None` until chosen: 1 on a GPU, 0.5 on a software
/// rasteriser (Mesa's lavapipe), whose cost grows with every pixel shaded.
#[derive(Resource, Debug, Clone, Copy, Default)]
pub struct RenderScale(pub Option<f32>);

#[derive(Component)]
struct RobotPart(usize);

/// The patient's body mesh.
#[derive(Component)]
pub(crate) struct PatientSkin;

#[derive(Component)]
struct ProbeMarker;

/// The expert's probe, drawn translucent where the trainer's ghost is.
#[derive(Component)]
struct GhostProbe;

/// What the scene built from the view, to rebuild only on change.
#[derive(Resource, Default)]
struct SceneState {
    body: Option<Arc<PatientBody>>,
    patient: Option<ScenePatient>,
    solid_dims: Vec<(u8, [f32; 3])>,
}

/// The patient's mesh at rest, its render mesh and the breathing offsets that mesh shows.
struct ScenePatient {
    mesh: PatientMesh,
    handle: Handle<Mesh>,
    shown: Option<RegionOffsets>,
}

#[derive(Resource)]
struct Palette {
    link: Handle<StandardMaterial>,
    probe: Handle<StandardMaterial>,
    skin: Handle<StandardMaterial>,
}

/// The newest view, for the scene and the panels.
#[derive(Debug, Resource, Default)]
pub struct CurrentView(pub View);

#[derive(Debug)]
pub struct ScenePlugin;

impl Plugin for ScenePlugin {
    fn build(&self, app: &mut App) {
        app.init_resource::<SceneState>()
            .init_resource::<CurrentView>()
            .init_resource::<SceneLabels>()
            .add_systems(Startup, setup)
            .init_resource::<SceneRate>()
            .init_resource::<RenderScale>()
            .add_systems(
                Update,
                (
                    throttle_scene,
                    sync_patient,
                    sync_robot,
                    draw_force,
                    draw_plan,
                    orbit,
                    draw_body_plan,
                    draw_ghost,
                )
                    .chain(),
            );
    }
}

fn setup(
    mut commands: Commands,
    mut meshes: ResMut<Assets<Mesh>>,
    mut materials: ResMut<Assets<StandardMaterial>>,
    mut images: ResMut<Assets<Image>>,
) {
    commands.insert_resource(ClearColor(Color::srgb(0.11, 0.12, 0.14)));
    commands.insert_resource(bevy::light::GlobalAmbientLight {
        color: Color::WHITE,
        brightness: 400.0,
        ..default()
    });
    commands.spawn((
        DirectionalLight {
            illuminance: 6000.0,
            shadow_maps_enabled: false,
            ..default()
        },
        Transform::from_xyz(1.0, 3.0, 2.0).looking_at(Vec3::ZERO, Vec3::Y),
    ));
    // The world camera renders into an image that the central panel shows (see `SceneTarget`).
    let target = images.add(SceneTarget::image(UVec2::new(640, 480)));
    let orbit = OrbitCamera::preset(CameraPreset::Overview);
    commands.spawn((
        Camera3d::default(),
        Camera {
            order: -1,
            ..default()
        },
        bevy::camera::RenderTarget::Image(target.clone().into()),
        // Software rasterisers pay for every sample: no multisampling.
        Msaa::Off,
        orbit.transform(Vec3::new(0.2, 0.1, 0.0)),
        orbit,
        WorldCamera,
    ));
    commands.insert_resource(SceneTarget {
        image: target,
        size_px: UVec2::new(640, 480),
        egui_id: None,
    });
    let (hx, hy, hz) = BED_HALF_EXTENTS_M;
    commands.spawn((
        Mesh3d(meshes.add(Cuboid::new(
            2.0 * hx as f32,
            2.0 * hz as f32,
            2.0 * hy as f32,
        ))),
        MeshMaterial3d(materials.add(Color::srgb(0.55, 0.6, 0.68))),
        Transform::from_xyz(BED_CENTRE_X_M as f32, -hz as f32, 0.0),
    ));
    commands.spawn((
        Mesh3d(meshes.add(Plane3d::default().mesh().size(6.0, 6.0))),
        MeshMaterial3d(materials.add(Color::srgb(0.2, 0.21, 0.23))),
        Transform::from_xyz(0.4, -2.0 * hz as f32, 0.0),
    ));
    commands.insert_resource(Palette {
        link: materials.add(Color::srgb(0.92, 0.92, 0.94)),
        probe: materials.add(Color::srgb(0.25, 0.45, 0.8)),
        skin: materials.add(StandardMaterial {
            base_color: Color::srgb(0.86, 0.68, 0.58),
            perceptual_roughness: 0.8,
            ..default()
        }),
    });
    commands.spawn((
        Mesh3d(meshes.add(Sphere::new(0.006))),
        MeshMaterial3d(materials.add(Color::srgb(1.0, 0.55, 0.1))),
        Transform::default(),
        ProbeMarker,
    ));
    // A unit box, scaled to the probe's head where it is drawn.
    commands.spawn((
        Mesh3d(meshes.add(Cuboid::new(1.0, 1.0, 1.0))),
        MeshMaterial3d(materials.add(StandardMaterial {
            base_color: GHOST_COLOUR.with_alpha(0.4),
            alpha_mode: AlphaMode::Blend,
            ..default()
        })),
        Transform::default(),
        Visibility::Hidden,
        GhostProbe,
    ));
}

/// The ghost's colour (the trainer panel's).
pub const GHOST_COLOUR: Color = Color::srgb(0.43, 0.9, 0.59);

/// The expert's ghost, where the trainer shows it: its probe head (translucent) at the trainee's time
/// since the hand-over, and its whole path.
fn draw_ghost(
    view: Res<CurrentView>,
    ui: Res<crate::panels::UiState>,
    mut gizmos: Gizmos,
    mut ghost: Query<(&mut Transform, &mut Visibility), With<GhostProbe>>,
) {
    let Ok((mut transform, mut visibility)) = ghost.single_mut() else {
        return;
    };
    let v = &view.0;
    let head = v.solids.iter().find_map(|s| match s {
        Solid::Cuboid {
            world_from_box,
            half_m,
        } => Some((v.world_from_probe.inverse() * world_from_box, *half_m)),
        Solid::Capsule { .. } => None,
    });
    let placed = ui.trainer.ghost_track().and_then(|g| {
        let pose = g.pose_at(v.time_s - v.started_at_s?)?;
        let (probe_from_box, half_m) = head?;
        Some((g, pose * probe_from_box, half_m))
    });
    let Some((g, world_from_box, half_m)) = placed else {
        *visibility = Visibility::Hidden;
        return;
    };
    *transform = iso_to_transform(&world_from_box).with_scale(Vec3::new(
        2.0 * half_m.x as f32,
        2.0 * half_m.y as f32,
        2.0 * half_m.z as f32,
    ));
    *visibility = Visibility::Visible;
    gizmos.linestrip(
        g.path_m(0.05).iter().map(to_bevy),
        GHOST_COLOUR.with_alpha(0.7),
    );
}

/// The render mesh of the patient at rest, in Bevy's frame (one mesh: trunk, head and limbs).
pub fn patient_render_mesh(patient: &PatientMesh) -> Mesh {
    let bevy = |p: &[f32; 3]| [p[0], p[2], -p[1]];
    Mesh::new(
        PrimitiveTopology::TriangleList,
        // Kept in the main world too: breathing rewrites the skin's positions.
        RenderAssetUsages::default(),
    )
    .with_inserted_attribute(
        Mesh::ATTRIBUTE_POSITION,
        patient.positions.iter().map(bevy).collect::<Vec<_>>(),
    )
    .with_inserted_attribute(
        Mesh::ATTRIBUTE_NORMAL,
        patient.normals.iter().map(bevy).collect::<Vec<_>>(),
    )
    .with_inserted_indices(Indices::U32(patient.indices.clone()))
}

/// Moves the skin of `mesh` (made by [`patient_render_mesh`]) to the regions breathed by `offsets`, as
/// the physics moves the contact surfaces. False when the mesh has no positions to move.
pub fn breathe_render_mesh(
    mesh: &mut Mesh,
    patient: &PatientMesh,
    offsets: &RegionOffsets,
) -> bool {
    let Ok(bevy::mesh::VertexAttributeValues::Float32x3(pos)) =
        mesh.try_attribute_mut(Mesh::ATTRIBUTE_POSITION)
    else {
        return false;
    };
    if pos.len() != patient.positions.len() {
        return false;
    }
    // Breathing moves along the world z, which is Bevy's y.
    for (v, z) in patient.breathing_heights(offsets) {
        pos[v][1] = z;
    }
    true
}

/// The patient: built when the subject changes; its skin moves with the breathing offsets whenever the
/// 3-D view renders.
fn sync_patient(
    mut commands: Commands,
    view: Res<CurrentView>,
    mut state: ResMut<SceneState>,
    palette: Res<Palette>,
    mut meshes: ResMut<Assets<Mesh>>,
    patients: Query<Entity, With<PatientSkin>>,
    cams: Query<&Camera, With<WorldCamera>>,
) {
    let Some(body) = view.0.body.clone() else {
        return;
    };
    let same = state
        .body
        .as_ref()
        .is_some_and(|b| Arc::ptr_eq(b, &body) || **b == *body);
    if !same {
        for e in &patients {
            commands.entity(e).despawn();
        }
        let mesh = PatientMesh::new(&body);
        let handle = meshes.add(patient_render_mesh(&mesh));
        commands.spawn((
            Mesh3d(handle.clone()),
            MeshMaterial3d(palette.skin.clone()),
            Transform::default(),
            // Breathing moves the vertices, which the bounds computed at spawn do not follow.
            bevy::camera::visibility::NoFrustumCulling,
            PatientSkin,
        ));
        state.patient = Some(ScenePatient {
            mesh,
            handle,
            shown: None,
        });
        state.body = Some(body.clone());
    }
    // Rewriting the mesh uploads it again: only for a frame the view renders, and on change.
    if !cams.iter().any(|c| c.is_active) {
        return;
    }
    let Some(patient) = state.patient.as_mut() else {
        return;
    };
    let offsets = body.offsets_at(view.0.time_s);
    if patient.shown == Some(offsets) {
        return;
    }
    if let Some(mut mesh) = meshes.get_mut(&patient.handle)
        && breathe_render_mesh(&mut mesh, &patient.mesh, &offsets)
    {
        patient.shown = Some(offsets);
    }
}

fn solid_dims(s: &Solid) -> (u8, [f32; 3]) {
    match s {
        Solid::Capsule { a, b, radius_m } => (0, [*radius_m as f32, (b - a).norm() as f32, 0.0]),
        Solid::Cuboid { half_m, .. } => (1, [half_m.x as f32, half_m.y as f32, half_m.z as f32]),
    }
}

fn solid_transform(s: &Solid) -> Transform {
    match s {
        Solid::Capsule { a, b, .. } => {
            let mid = Point3::from((a.coords + b.coords) / 2.0);
            let d = to_bevy(&(b - a));
            let rot = if d.length() > 1e-9 {
                Quat::from_rotation_arc(Vec3::Y, d.normalize())
            } else {
                Quat::IDENTITY
            };
            Transform::from_translation(to_bevy(&mid.coords)).with_rotation(rot)
        }
        Solid::Cuboid { world_from_box, .. } => iso_to_transform(world_from_box),
    }
}

/// The arm and probe: meshes when the set of solids changes, transforms every frame.
fn sync_robot(
    mut commands: Commands,
    view: Res<CurrentView>,
    mut state: ResMut<SceneState>,
    palette: Res<Palette>,
    mut meshes: ResMut<Assets<Mesh>>,
    mut parts: Query<(Entity, &RobotPart, &mut Transform), Without<ProbeMarker>>,
    mut marker: Query<&mut Transform, With<ProbeMarker>>,
) {
    let solids = &view.0.solids;
    let dims: Vec<_> = solids.iter().map(solid_dims).collect();
    let changed = dims.len() != state.solid_dims.len()
        || dims
            .iter()
            .zip(&state.solid_dims)
            .any(|(a, b)| a.0 != b.0 || a.1.iter().zip(&b.1).any(|(x, y)| (x - y).abs() > 1e-4));
    if changed {
        for (e, _, _) in &parts {
            commands.entity(e).despawn();
        }
        for (i, s) in solids.iter().enumerate() {
            let (mesh, material) = match s {
                Solid::Capsule { a, b, radius_m } => (
                    meshes.add(Capsule3d::new(*radius_m as f32, (b - a).norm() as f32)),
                    palette.link.clone(),
                ),
                Solid::Cuboid { half_m, .. } => (
                    meshes.add(Cuboid::new(
                        2.0 * half_m.x as f32,
                        2.0 * half_m.y as f32,
                        2.0 * half_m.z as f32,
                    )),
                    palette.probe.clone(),
                ),
            };
            commands.spawn((
                Mesh3d(mesh),
                MeshMaterial3d(material),
                solid_transform(s),
                RobotPart(i),
            ));
        }
        state.solid_dims = dims;
    } else {
        for (_, p, mut t) in &mut parts {
            if let Some(s) = solids.get(p.0) {
                *t = solid_transform(s);
            }
        }
    }
    // The marker on the probe's -x side: the image's left edge (u = 0) is that side.
    if let Some(Solid::Cuboid {
        world_from_box,
        half_m,
    }) = solids.iter().find(|s| matches!(s, Solid::Cuboid { .. }))
        && let Ok(mut t) = marker.single_mut()
    {
        let p = world_from_box * Point3::new(-half_m.x - 0.004, 0.0, -half_m.z * 0.5);
        t.translation = to_bevy(&p.coords);
    }
}

/// The force the probe presses with, drawn from the face centre into the patient (2 cm per N), and the
/// cable leaving the top of the probe on the marker side.
fn draw_force(view: Res<CurrentView>, mut gizmos: Gizmos) {
    let v = &view.0;
    let face = v.world_from_probe.translation.vector;
    if let Some(w) = v.wrench {
        // Patient on probe, probe frame: the probe pushes with the opposite force.
        let f_world = v.world_from_probe.rotation * (-w.force_n);
        if f_world.norm() > 0.05 {
            let end = face + f_world * ARROW_M_PER_N;
            gizmos.arrow(to_bevy(&face), to_bevy(&end), Color::srgb(1.0, 0.2, 0.2));
        }
    }
    if let Some(Solid::Cuboid {
        world_from_box,
        half_m,
    }) = v.solids.iter().find(|s| matches!(s, Solid::Cuboid { .. }))
    {
        let top = world_from_box * Point3::new(-half_m.x * 0.6, 0.0, -half_m.z);
        let out = world_from_box * Point3::new(-half_m.x * 1.6, 0.0, -half_m.z - 0.06);
        gizmos.line(
            to_bevy(&top.coords),
            to_bevy(&out.coords),
            Color::srgb(0.1, 0.1, 0.1),
        );
    }
}

/// The driving policy's plan as a future probe path (the executed part solid orange, the rest faint),
/// the plans sampled on demand (blue-grey), and the guidance's push at the probe (blue, drawn 20x its
/// size: it is a fraction of a millimetre per action).
fn draw_plan(view: Res<CurrentView>, ui: Res<crate::panels::UiState>, mut gizmos: Gizmos) {
    let v = &view.0;
    let Some(e) = v.explanation.as_ref().filter(|_| ui.show_plan) else {
        return;
    };
    let points = |p: &sono_decide::PlannedPath| -> Vec<Vec3> {
        p.positions_world_m()
            .iter()
            .map(|q| to_bevy(&q.coords))
            .collect()
    };
    for sample in v.sampled_plans.iter() {
        gizmos.linestrip(points(sample), Color::srgba(0.55, 0.65, 0.85, 0.8));
    }
    if let Some(plan) = &e.plan {
        let path = points(plan);
        let split = (plan.executed + 1).min(path.len());
        gizmos.linestrip(path[..split].iter().copied(), Color::srgb(1.0, 0.6, 0.15));
        gizmos.linestrip(
            path[split.saturating_sub(1)..].iter().copied(),
            Color::srgba(1.0, 0.6, 0.15, 0.35),
        );
        if let Some(g) = e.guidance_probe_m
            && let Some(from) = plan.world_from_probe.first()
        {
            let push = from.rotation * g * (plan.executed as f64 * 20.0);
            if push.norm() > 1e-4 {
                let face = v.world_from_probe.translation.vector;
                gizmos.arrow(
                    to_bevy(&face),
                    to_bevy(&(face + push)),
                    Color::srgb(0.35, 0.65, 1.0),
                );
            }
        }
    }
}

/// Names to print over the 3-D view, each at its point's place as shares of the view (0 to 1 from the
/// top left): the body plan's points, placed each frame for the viewport to label.
#[derive(Resource, Debug, Default, Clone)]
pub struct SceneLabels(pub Vec<(String, Vec2)>);

/// Height the body plan is drawn above the skin, so that the skin does not hide it (m).
const PLAN_LIFT_M: f64 = 0.002;

/// The colour of a body plan's point: landmarks white, the intercostal start cyan, plane starts orange.
pub fn plan_point_colour(name: &str) -> Color {
    match name {
        "xiphoid" | "navel" => Color::WHITE,
        "intercostal" => Color::srgb(0.3, 0.9, 1.0),
        _ => Color::srgb(1.0, 0.6, 0.15),
    }
}

/// What the driving decision maker planned on the body: the scan region's outline (green loop on the
/// skin), its landmarks and the searches' starts (dots), with their names placed for the viewport.
fn draw_body_plan(
    view: Res<CurrentView>,
    mut gizmos: Gizmos,
    mut labels: ResMut<SceneLabels>,
    cams: Query<(&Camera, &GlobalTransform), With<WorldCamera>>,
    target: Res<SceneTarget>,
) {
    labels.0.clear();
    let Some(plan) = view
        .0
        .explanation
        .as_ref()
        .and_then(|e| e.body_plan.as_ref())
    else {
        return;
    };
    let lift = |p: &Point3<f64>| to_bevy(&(p.coords + Vector3::z() * PLAN_LIFT_M));
    let mut outline: Vec<Vec3> = plan.outline_world_m.iter().map(lift).collect();
    if let Some(first) = outline.first().copied() {
        outline.push(first);
    }
    gizmos.linestrip(outline, Color::srgb(0.3, 0.95, 0.45));
    let camera = cams.single().ok();
    let size = target.size_px.as_vec2().max(Vec2::ONE);
    for (name, p) in &plan.points_world_m {
        let at = lift(p);
        gizmos.sphere(
            Isometry3d::from_translation(at),
            0.005,
            plan_point_colour(name),
        );
        if let Some(px) = camera.and_then(|(c, t)| c.world_to_viewport(t, at).ok()) {
            labels.0.push((name.clone(), px / size));
        }
    }
}

/// Mouse: drag with the right button to orbit, wheel to zoom (when the pointer is not over a panel).
/// The close-up preset follows the probe.
fn orbit(
    view: Res<CurrentView>,
    mut cams: Query<(&mut OrbitCamera, &mut Transform), With<WorldCamera>>,
    buttons: Res<ButtonInput<MouseButton>>,
    motion: Res<bevy::input::mouse::AccumulatedMouseMotion>,
    scroll: Res<bevy::input::mouse::AccumulatedMouseScroll>,
    pointer: Res<crate::panels::PointerOverUi>,
) {
    let Ok((mut orbit, mut t)) = cams.single_mut() else {
        return;
    };
    if !pointer.0 {
        if buttons.pressed(MouseButton::Right) {
            orbit.yaw -= motion.delta.x * 0.005;
            orbit.pitch = (orbit.pitch + motion.delta.y * 0.005).clamp(0.05, 1.5);
        }
        orbit.distance = (orbit.distance * (1.0 - scroll.delta.y * 0.1)).clamp(0.1, 6.0);
    }
    let probe = to_bevy(&view.0.world_from_probe.translation.vector);
    let focus = match orbit.preset {
        CameraPreset::Overview => Vec3::new(0.3, 0.1, 0.0),
        _ => probe,
    };
    *t = orbit.transform(focus);
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Translation3, UnitQuaternion};

    #[test]
    fn poses_map_into_bevy_frame_consistently() {
        // A probe pose tilted and turned: a point in its frame lands where the Bevy transform puts it.
        let iso = Isometry3::from_parts(
            Translation3::new(0.3, -0.1, 0.2),
            UnitQuaternion::from_euler_angles(0.4, -0.2, 1.1),
        );
        let t = iso_to_transform(&iso);
        for local in [
            Point3::new(0.0, 0.0, 0.05),
            Point3::new(0.02, -0.01, 0.0),
            Point3::new(-0.03, 0.04, -0.02),
        ] {
            let world = to_bevy(&(iso * local).coords);
            // A mesh attached by `iso_to_transform` keeps the simulation's local coordinates (the
            // probe head's box is built that way): its point lands where the simulation has it.
            let mesh_point = Vec3::new(local.x as f32, local.y as f32, local.z as f32);
            let drawn = t.transform_point(mesh_point);
            assert!((world - drawn).length() < 1e-6, "{world} vs {drawn}");
        }
        // World up (z) is Bevy up (y).
        assert!((to_bevy(&Vector3::z()) - Vec3::Y).length() < 1e-6);
    }

    #[test]
    fn scene_rate_limits_renders() {
        let mut every = SceneRate::new(None);
        assert!(every.due(0.0) && every.due(0.001));
        let mut r = SceneRate::new(Some(8.0));
        let renders = (0..100).filter(|k| r.due(*k as f64 * 0.02)).count();
        // 2 s at 50 frames/s: 8 Hz means one render in every 7 frames (0.14 s), 15 in all.
        assert_eq!(renders, 15);
    }

    #[test]
    fn patient_mesh_covers_the_body_and_skips_the_bed() {
        let subject = sono_sim::subject::Subject::generate(sono_sim::subject::Split::Train, 3);
        let body = PatientBody::from_subject(&subject);
        let patient = PatientMesh::new(&body);
        let mut mesh = patient_render_mesh(&patient);
        let Some(Indices::U32(idx)) = mesh.indices() else {
            panic!("no indices")
        };
        assert_eq!(idx, &patient.indices, "one mesh: the whole closed body");
        let pos = mesh
            .attribute(Mesh::ATTRIBUTE_POSITION)
            .and_then(|a| a.as_float3())
            .unwrap();
        // The simulation's vertices in Bevy's frame, from the feet to the head, none under the bed top
        // (the back of the head rests a few millimetres into it).
        for (p, q) in pos.iter().zip(&patient.positions) {
            let q = Vector3::new(q[0].into(), q[1].into(), q[2].into());
            assert!((Vec3::from_array(*p) - to_bevy(&q)).length() < 1e-6);
        }
        let (lo, hi) = pos.iter().fold((f32::MAX, f32::MIN), |(lo, hi), p| {
            (lo.min(p[0]), hi.max(p[0]))
        });
        assert!(hi - lo > 1.4, "feet to head: {lo}..{hi}");
        assert!(pos.iter().all(|p| p[1] > -0.006), "under the bed");
        // Breathing moves the skin onto the breathed contact surface (mid-inspiration).
        let t_s = 0.25 * 60.0 / body.breathing.rate_per_min;
        assert!(breathe_render_mesh(
            &mut mesh,
            &patient,
            &body.offsets_at(t_s)
        ));
        let pos = mesh
            .attribute(Mesh::ATTRIBUTE_POSITION)
            .and_then(|a| a.as_float3())
            .unwrap();
        let mut checked = 0;
        for s in &patient.skin {
            let p = pos[s.vertex as usize];
            let (x, y) = (f64::from(p[0]), -f64::from(p[2]));
            if let Some(h) = body.surface_height_m(x, y, t_s) {
                assert!(
                    (f64::from(p[1]) - h).abs() < 1e-6,
                    "skin at {p:?}, surface {h}"
                );
                checked += 1;
            }
        }
        assert!(checked > 1000, "{checked} skin vertices");
    }
}
