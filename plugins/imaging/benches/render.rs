//! One 256 x 256 linear-probe frame of the default subject's lower neck at 5 N. Target: 4 ms or less.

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

criterion_group!(benches, bench);
criterion_main!(benches);
