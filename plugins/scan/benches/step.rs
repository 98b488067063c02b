//! Step costs of the default scan, measured in contact (the 5 N hold on the breathing default subject):
//! - `sim/step_in_contact`: one 1 kHz `SimWorld::step` (arm multibody, breathing patient, soft contact,
//!   F/T sensor). Target: 25 us or less.
//! - `sim/contact_model`: the contact model alone (95 face elements against the body surfaces).
//! - `scan/app_update_10_steps`: one `App::update` of the headless scan: ten fixed steps through the ECS
//!   with contact estimation, the routine, the controller and the recorder.
//! - `control/force_impedance` and `control/force_position`: one 1 kHz controller step in contact
//!   (Jacobian, mass matrix and null-space projector; limiter, PID and 3 IK iterations). Target: 10 us.
//! - `reconstruct/live_insert_labelled` and `reconstruct/live_cloud`: the app's live reconstruction
//!   of the default subject's liver at 3 mm, a curvilinear frame added by its label map, and what the
//!   3-D view draws made from it (after 40 frames of a sweep; the worker makes it twice a second).
//! - `coach/view_after_40s` and `coach/push_frame_read`: the trainer's live verdicts on the liver
//!   protocol exercise, what the app's coach worker publishes four times a second after 40 s of an
//!   attempt (1 200 frames, 4 000 force and position samples), and a frame pushed with the shipped
//!   plane classifier reading it (at most every 0.1 s of the attempt).

use std::hint::black_box;
use std::time::{Duration, Instant};

use criterion::{Criterion, criterion_group, criterion_main};
use sono_control::routine::Phase;
use sono_scan::scan::ScanApp;
use sono_scan::scenario::Scenario;
use sono_sim::contact::{ContactField, compute_contact};
use sono_sim::plugin::{JointTorqueCommand, Sim};

fn scan_in_contact() -> ScanApp {
    let mut scenario = Scenario::find("default").expect("default scenario");
    // The longest hold a scenario may ask for (an hour): far more than a benchmark run simulates.
    scenario.routine.hold_s = 3600.0;
    let mut scan = ScanApp::new(&scenario, None).expect("scan builds");
    while scan.routine().phase() != Phase::Hold {
        scan.update().expect("scan runs");
    }
    scan
}

fn bench(c: &mut Criterion) {
    let mut group = c.benchmark_group("sim");
    let mut scan = scan_in_contact();
    group.bench_function("step_in_contact", |b| {
        b.iter_custom(|iters| {
            let mut total = Duration::ZERO;
            for _ in 0..iters {
                // Keep the controller in the loop (untimed) so the probe stays in contact.
                scan.app.update();
                let world = scan.app.world_mut();
                let torque = world.resource::<JointTorqueCommand>().0;
                let mut sim = world.resource_mut::<Sim>();
                sim.0.command_torque(&torque);
                let t0 = Instant::now();
                sim.0.step();
                total += t0.elapsed();
            }
            total
        })
    });
    let world = &scan.app.world().resource::<Sim>().0;
    let state = world.state();
    assert!(
        state.contact.contact_fraction() > 0.9,
        "benchmark must run in contact"
    );
    let mut field = ContactField::default();
    group.bench_function("contact_model", |b| {
        b.iter(|| {
            compute_contact(
                &world.config.contact,
                &world.face,
                &state.world_from_probe,
                &state.probe_twist_world,
                &world.body,
                state.time_s,
                &mut field,
            );
            black_box(field.force_world_n)
        })
    });
    group.finish();

    let mut group = c.benchmark_group("scan");
    let mut scan = scan_in_contact();
    group.bench_function("app_update_10_steps", |b| b.iter(|| scan.app.update()));
    group.finish();
}

fn bench_controllers(c: &mut Criterion) {
    use sono_control::force_impedance::{AxisMode, ImpedanceTarget};
    use sono_control::plugin::Controllers;
    use sono_control::target::ProbeTarget;
    use sono_sim::plugin::Sensors;

    let mut scan = scan_in_contact();
    let (sensors, contact) = {
        let w = scan.app.world();
        (
            w.resource::<Sensors>().clone(),
            scan.sensed_contact().expect("calibrated"),
        )
    };
    let pose = scan.sim().state().world_from_probe;
    let mut group = c.benchmark_group("control");
    let mut controllers = scan.app.world_mut().resource_mut::<Controllers>();
    let ctl = &mut *controllers;
    let target = ImpedanceTarget {
        world_from_probe: pose,
        z_mode: AxisMode::Force {
            pressing_force_n: 5.0,
        },
    };
    group.bench_function("force_impedance", |b| {
        b.iter(|| {
            black_box(ctl.force_impedance.torque(
                &ctl.kin,
                &sensors.q_rad,
                &sensors.qd_rad_per_s,
                &contact,
                &target,
                1e-3,
            ))
        })
    });
    let target = ProbeTarget {
        world_from_probe: pose,
        pressing_force_n: 5.0,
        stamp_s: 0.0,
    };
    group.bench_function("force_position", |b| {
        b.iter(|| {
            black_box(ctl.force_position.torque(
                &ctl.kin,
                &sensors.q_rad,
                &sensors.qd_rad_per_s,
                &contact,
                &target,
                1e-3,
            ))
        })
    });
    group.finish();
}

fn bench_live_reconstruction(c: &mut Criterion) {
    use sono_scan::reconstruct::{LIVE_VOXEL_M, StructureReconstruction};
    use sono_scan::task::Task;
    use sono_sim::subject::Subject;
    const PROBE: &str = "curvilinear_c5_2";
    let subject = Subject::load(&sono_sim::assets::subject("default")).expect("default subject");
    // A transverse sweep down the right lobe, 2.5 mm a frame.
    let frames: Vec<_> = sono_scan::views::right_lobe_sweep(&subject, PROBE, 40, 0.0025, 0.0)
        .expect("sweep")
        .into_iter()
        .map(|(_, f, pose)| (f, pose))
        .collect();
    let mut r = StructureReconstruction::new(Task::Liver, &subject, PROBE, LIVE_VOXEL_M)
        .expect("reconstruction");
    for (f, pose) in &frames {
        r.insert_labelled(f.width, f.height, &f.pixels, &f.labels, pose);
    }
    let mut group = c.benchmark_group("reconstruct");
    group.bench_function("live_cloud", |b| b.iter(|| black_box(r.cloud())));
    let (f, pose) = &frames[20];
    group.bench_function("live_insert_labelled", |b| {
        b.iter(|| r.insert_labelled(f.width, f.height, &f.pixels, &f.labels, pose))
    });
    group.finish();
}

fn bench_coach(c: &mut Criterion) {
    use sono_scan::exercise::Exercise;
    use sono_scan::exercise::assess::PlaneReader;
    use sono_scan::exercise::coach::Coach;
    use sono_scan::exercise::trace::TraceFrame;
    use sono_sim::subject::Subject;
    let exercise = Exercise::find("liver-4-protocol").expect("the protocol exercise");
    let subject = Subject::load(&sono_sim::assets::subject("default")).expect("default subject");
    let frames: Vec<TraceFrame> =
        sono_scan::views::right_lobe_sweep(&subject, "curvilinear_c5_2", 40, 0.0025, 0.0)
            .expect("sweep")
            .into_iter()
            .map(|(_, f, _)| TraceFrame {
                time_s: 0.0,
                width: f.width,
                height: f.height,
                pixels: std::sync::Arc::new(f.pixels),
                truth: f.truth,
            })
            .collect();
    let perception = sono_policies::liver::LiverPerception::shipped().expect("liver perception");
    let reader: &dyn PlaneReader = &perception;
    // 40 s: frames at 30 Hz (the sweep's 40 in turn), force and position at 100 Hz.
    let mut coach = Coach::new(&exercise, Some(reader));
    for k in 0..1200 {
        let mut f = frames[k % frames.len()].clone();
        f.time_s = k as f64 / 30.0;
        coach.push_frame(&f);
    }
    for k in 0..4000 {
        let t = k as f64 / 100.0;
        coach.push_force(t, 5.0 + (t * 1.3).sin());
        coach.push_position(t, nalgebra::Vector3::new(0.001 * t, 0.0, 0.0));
    }
    let mut group = c.benchmark_group("coach");
    group.bench_function("view_after_40s", |b| b.iter(|| black_box(coach.view())));
    let mut t = 40.0;
    group.bench_function("push_frame_read", |b| {
        b.iter(|| {
            // Each frame a classifier period after the last: every push reads.
            t += 0.1;
            let mut f = frames[20].clone();
            f.time_s = t;
            coach.push_frame(&f);
        })
    });
    group.finish();
}

criterion_group!(
    benches,
    bench,
    bench_controllers,
    bench_live_reconstruction,
    bench_coach
);
criterion_main!(benches);
