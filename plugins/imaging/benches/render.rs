//! One 256 x 256 linear-probe frame of the default subject's lower neck at 5 N (target: 4 ms or less),
//! and the RGB-D cameras: the 96 x 72 wrist camera (target: 1 ms or less) and the 160 x 120 overhead one.

use std::hint::black_box;

use criterion::{Criterion, criterion_group, criterion_main};
use sono_imaging::bmode::{LinearImagingConfig, ProbeView, render_linear};
use sono_imaging::neck::NeckAnatomy;
use sono_imaging::speckle::ScatterField;
use sono_imaging::views::{named_view, press_onto_skin};
use sono_sim::patient::body::PatientBody;
use sono_sim::probe::ProbeSpec;
use sono_sim::subject::Subject;

fn bench(c: &mut Criterion) {
    let subject = Subject::load(&sono_sim::assets::subject("default")).expect("default subject");
    let face = ProbeSpec::load(&sono_sim::assets::probe("linear_l11_5"))
        .expect("probe")
        .face_elements();
    let body = PatientBody::from_subject(&subject);
    let (skin, tilt, force) = named_view(&subject, &body, "carotid-low").expect("view");
    let v = press_onto_skin(&face, &body, &skin, tilt, force);
    let anatomy = NeckAnatomy::new(&subject);
    let config = LinearImagingConfig::default();
    let view = ProbeView {
        world_from_probe: &v.world_from_probe,
        face: &face,
        contact: &v.contact,
        time_s: 0.0,
        pressing_force_n: v.pressing_force_n,
    };
    c.bench_function("imaging/linear_256x256", |b| {
        b.iter(|| {
            black_box(render_linear(
                &config,
                &anatomy,
                &ScatterField { seed: 1 },
                &view,
            ))
        })
    });
}

fn bench_cameras(c: &mut Criterion) {
    use sono_imaging::camera::{
        CameraConfig, probe_from_wrist_camera, render_rgbd, world_from_overhead_camera,
    };
    let world = sono_sim::world::shipped_world("linear_l11_5", "default", 0).expect("world");
    let (skin, tilt, force) = named_view(&world.subject, &world.body, "carotid-low").expect("view");
    let v = press_onto_skin(&world.face, &world.body, &skin, tilt, force);
    let wrist = v.world_from_probe * probe_from_wrist_camera();
    c.bench_function("camera/wrist_96x72", |b| {
        b.iter(|| black_box(render_rgbd(&CameraConfig::wrist(), &wrist, &world, 1)))
    });
    let overhead = world_from_overhead_camera(0.3);
    c.bench_function("camera/overhead_160x120", |b| {
        b.iter(|| black_box(render_rgbd(&CameraConfig::overhead(), &overhead, &world, 1)))
    });
}

criterion_group!(benches, bench, bench_cameras);
criterion_main!(benches);
