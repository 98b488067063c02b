//! One 256 x 256 linear-probe frame of the default subject's lower neck at 5 N (target: 4 ms or less on
//! one core; also timed on two threads, `_2threads`),
//! one 256 x 256 curvilinear frame of liver plane 4 at 6 N (target: 8 ms or less),
//! and the RGB-D cameras: the 96 x 72 wrist camera (target: 1 ms or less) and the 160 x 120 overhead one;
//! and compounding that curvilinear frame into a 3 mm grid over the abdomen (`reconstruct/insert`,
//! target: 33 ms or less on one core, the 30 Hz stream).

use std::hint::black_box;

use criterion::{Criterion, criterion_group, criterion_main};
use sono_imaging::anatomy::PatientAnatomy;
use sono_imaging::bmode::{BmodeRenderer, ImagingConfig, ProbeView};
use sono_imaging::speckle::ScatterField;
use sono_imaging::views::{StaticView, named_view};
use sono_sim::patient::body::PatientBody;
use sono_sim::probe::{FaceElement, ProbeSpec};
use sono_sim::subject::Subject;

/// The default subject under a named view, placed on the body with the view's probe.
struct Placed {
    subject: Subject,
    config: ImagingConfig,
    face: Vec<FaceElement>,
    view: StaticView,
}

impl Placed {
    fn new(view_name: &str) -> Self {
        let subject =
            Subject::load(&sono_sim::assets::subject("default")).expect("default subject");
        let body = PatientBody::from_subject(&subject);
        let spec = named_view(&subject, &body, view_name).expect("view");
        let probe = ProbeSpec::load(&sono_sim::assets::probe(spec.probe)).expect("probe");
        let face = probe.face_elements();
        let view = spec.place(&face, &body);
        Self {
            config: ImagingConfig::for_probe(&probe),
            subject,
            face,
            view,
        }
    }

    fn probe_view(&self) -> ProbeView<'_> {
        ProbeView {
            world_from_probe: &self.view.world_from_probe,
            face: &self.face,
            contact: &self.view.contact,
            time_s: 0.0,
            pressing_force_n: self.view.pressing_force_n,
        }
    }
}

/// One frame of a named view of the default subject, with the view's probe.
fn bench_view(c: &mut Criterion, name: &str, view_name: &str) {
    let placed = Placed::new(view_name);
    let anatomy = PatientAnatomy::new(&placed.subject);
    let renderer = BmodeRenderer::new(placed.config.clone());
    let view = placed.probe_view();
    // The targets are for one core; the scanlines are formed in parallel where rayon has threads.
    for (threads, suffix) in [(1, ""), (2, "_2threads")] {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .expect("thread pool");
        c.bench_function(&format!("{name}{suffix}"), |b| {
            b.iter(|| {
                pool.install(|| {
                    black_box(renderer.render(&anatomy, &ScatterField { seed: 1 }, &view))
                })
            })
        });
    }
}

fn bench(c: &mut Criterion) {
    bench_view(c, "imaging/linear_256x256", "carotid-low");
    bench_view(c, "imaging/curvilinear_256x256", "liver-plane-4");
}

fn bench_cameras(c: &mut Criterion) {
    use sono_imaging::camera::{
        CameraConfig, probe_from_wrist_camera, render_rgbd, world_from_overhead_camera,
    };
    let world = sono_sim::world::shipped_world("linear_l11_5", "default", 0).expect("world");
    let v = named_view(&world.subject, &world.body, "carotid-low")
        .expect("view")
        .place(&world.face, &world.body);
    let wrist = v.world_from_probe * probe_from_wrist_camera();
    c.bench_function("camera/wrist_96x72", |b| {
        b.iter(|| black_box(render_rgbd(&CameraConfig::wrist(), &wrist, &world, 1)))
    });
    let overhead = world_from_overhead_camera(0.3);
    c.bench_function("camera/overhead_160x120", |b| {
        b.iter(|| black_box(render_rgbd(&CameraConfig::overhead(), &overhead, &world, 1)))
    });
}

fn bench_reconstruct(c: &mut Criterion) {
    use sono_imaging::reconstruct::{Reconstruction, VoxelGrid};
    use sono_imaging::tissue::Label;
    let placed = Placed::new("liver-plane-4");
    let frame = BmodeRenderer::new(placed.config.clone()).render(
        &PatientAnatomy::new(&placed.subject),
        &ScatterField { seed: 1 },
        &placed.probe_view(),
    );
    let grid = VoxelGrid::over_abdomen(&placed.subject, 0.003);
    let mut r = Reconstruction::new(grid, 0.003);
    let liver = Label::Liver as u8;
    c.bench_function("reconstruct/insert_curvilinear_256x256", |b| {
        b.iter(|| {
            r.insert(
                &placed.config,
                &frame.pixels,
                |k, _| frame.labels[k] == liver,
                &placed.view.world_from_probe,
            );
            black_box(r.frames)
        })
    });
}

criterion_group!(benches, bench, bench_cameras, bench_reconstruct);
criterion_main!(benches);
