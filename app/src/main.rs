//! `sonodojo`: the interactive app. See README ("The app").

use std::path::PathBuf;

use anyhow::Result;
use bevy::prelude::*;
use bevy_egui::{EguiGlobalSettings, EguiPlugin, PrimaryEguiContext};
use clap::Parser;
use sono_scan::live::Decider;
use sono_sim::subject::Split;
use sono_teleop::plugin::TeleopPlugin;
use sonodojo_app::cloud::CloudPlugin;
use sonodojo_app::link::SimLink;
use sonodojo_app::panels::{Link, PanelsPlugin, ReplayState, UiState};
use sonodojo_app::replay::{Playback, Replay};
use sonodojo_app::scene::{
    CameraPreset, OrbitCamera, RenderScale, SOFTWARE_SCENE_RATE_HZ, ScenePlugin, SceneRate,
    WorldCamera,
};
use sonodojo_app::smoke::{Smoke, SmokePlugin};
use sonodojo_app::ui_state::{EpisodeChoice, Pickers, SessionSettings, SubjectPick, options_for};

#[derive(Parser, Debug)]
#[command(
    name = "sonodojo",
    about = "Robotic ultrasound simulator and teleoperation trainer"
)]
struct Cli {
    /// carotid or liver.
    #[arg(long, default_value = "carotid")]
    task: sono_scan::task::Task,
    /// routine (autonomous), scripted (scripted sonographer) or operator (devices).
    #[arg(long, default_value = "routine")]
    decider: Decider,
    /// Subject preset in assets/subjects (unless --split and --subject-seed are given).
    #[arg(long, default_value = "default")]
    subject: String,
    #[arg(long)]
    split: Option<Split>,
    #[arg(long)]
    subject_seed: Option<u64>,
    /// Episode seed.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Folder for recorded episodes.
    #[arg(long, default_value = "demos")]
    out: PathBuf,
    #[arg(long, default_value = "operator")]
    operator: String,
    /// Open this recorded episode (MCAP) in replay mode.
    #[arg(long)]
    replay: Option<PathBuf>,
    /// Start paused.
    #[arg(long)]
    paused: bool,
    /// Render this many frames, then exit (with --screenshot: save it first).
    #[arg(long)]
    frames: Option<u64>,
    /// Save a screenshot of the window (PNG) after --frames, with a JSON report beside it.
    #[arg(long)]
    screenshot: Option<PathBuf>,
    #[arg(long, default_value_t = 1280)]
    width: u32,
    #[arg(long, default_value_t = 720)]
    height: u32,
    /// Pixels of the 3-D view per window pixel (default: 1 on a GPU, 0.5 on a software rasteriser).
    #[arg(long, value_parser = parse_scale)]
    render_scale: Option<f32>,
    /// Most 3-D view frames per second, 0 for every frame (default: every frame on a GPU, 8 on a
    /// software rasteriser, so that the panels keep their rate).
    #[arg(long)]
    scene_rate_hz: Option<f64>,
    /// Do not open gamepads, SpaceMice or the haptic bridge.
    #[arg(long)]
    no_devices: bool,
    /// Start with the 3-D reconstruction hidden (the score panel's "3-D" box shows it; its coverage
    /// figure is reported either way).
    #[arg(long)]
    hide_reconstruction: bool,
    /// Start on a shipped trainer exercise (`assets/exercises/NAME.toml`): its task, subject and seed, with
    /// the operator driving (instead of --task, --subject, --decider and --seed).
    #[arg(long)]
    exercise: Option<String>,
    /// With --exercise: show the expert's ghost from the start (the scripted sonographer, or
    /// `--ghost policy:NAME`), as the trainer panel's box does.
    #[arg(long, value_name = "EXPERT", num_args = 0..=1, default_missing_value = "scripted", requires = "exercise")]
    ghost: Option<sono_scan::exercise::trainee::Trainee>,
    /// The 3-D view's camera to start with: overview, shoulder or close-up (the top bar's presets).
    #[arg(long, default_value = "overview", value_parser = parse_camera)]
    camera: CameraPreset,
}

fn parse_camera(s: &str) -> Result<CameraPreset, String> {
    let short = |p: CameraPreset| match p {
        CameraPreset::Overview => "overview",
        CameraPreset::OverTheShoulder => "shoulder",
        CameraPreset::ProbeCloseUp => "close-up",
    };
    CameraPreset::ALL
        .into_iter()
        .find(|p| short(*p) == s)
        .ok_or_else(|| format!("`{s}` is not a camera: overview, shoulder or close-up"))
}

fn parse_scale(s: &str) -> Result<f32, String> {
    match s.parse::<f32>() {
        Ok(v) if (0.1..=2.0).contains(&v) => Ok(v),
        _ => Err(format!("`{s}` is not a render scale between 0.1 and 2")),
    }
}

fn main() -> Result<()> {
    let cli = Cli::parse();
    let exercise = cli
        .exercise
        .as_deref()
        .map(sono_scan::exercise::Exercise::find)
        .transpose()?;
    let mut choice = EpisodeChoice {
        task: cli.task,
        subject: match (cli.split, cli.subject_seed) {
            (Some(split), Some(seed)) => SubjectPick::Generated {
                split,
                seed,
                bmi: None,
            },
            _ => SubjectPick::Preset(cli.subject.clone()),
        },
        decider: cli.decider,
        seed: cli.seed,
    };
    if let Some(e) = &exercise {
        choice = sonodojo_app::ui_state::exercise_choice(e);
    }
    let settings = SessionSettings {
        out: cli.out.clone(),
        operator: cli.operator.clone(),
        devices: if cli.no_devices {
            TeleopPlugin::keyboard_only()
        } else {
            TeleopPlugin::default()
        },
    };
    // Bad choices fail here, with the file and the reason, before a window opens.
    let options = options_for(&choice, &settings)?;
    let mut replay = ReplayState::default();
    if let Some(path) = &cli.replay {
        let r = Replay::open(path)?;
        replay.playback = Some(Playback::new(r.start_s));
        replay.path_text = path.display().to_string();
        replay.replay = Some(r);
    }
    // With a replay open the live episode starts paused.
    let paused = cli.paused || cli.replay.is_some();
    let link = SimLink::start(options, !paused);
    let mut ui_state = UiState::new(Pickers::new(choice), settings, paused);
    ui_state.show_reconstruction = !cli.hide_reconstruction;
    if let Some(e) = &exercise {
        let i = ui_state
            .trainer
            .exercises
            .as_ref()
            .ok()
            .and_then(|all| all.iter().position(|x| *x == *e));
        if i.is_none() {
            anyhow::bail!(
                "--exercise {}: the app trains on the shipped exercises (assets/exercises/)",
                e.name
            );
        }
        ui_state.trainer.select(i);
        if let Some(expert) = &cli.ghost {
            ui_state.trainer.ghost.show = true;
            ui_state.trainer.ghost.expert = expert.clone();
        }
        link.send(sonodojo_app::link::SimCommand::Coach(Some(Box::new(
            e.clone(),
        ))));
    }
    let mut app = App::new();
    app.add_plugins(DefaultPlugins.set(WindowPlugin {
        primary_window: Some(Window {
            title: "sonodojo".into(),
            resolution: (cli.width, cli.height).into(),
            ..default()
        }),
        ..default()
    }))
    .add_plugins(EguiPlugin::default())
    .insert_resource(Link(link))
    .insert_resource(replay)
    .insert_resource(ui_state)
    .add_plugins((ScenePlugin, CloudPlugin, PanelsPlugin))
    .insert_resource(SceneCli {
        render_scale: cli.render_scale,
        scene_rate_hz: cli.scene_rate_hz,
        camera: cli.camera,
    })
    .add_systems(PostStartup, choose_camera)
    .add_systems(Startup, (egui_camera, choose_render_scale));
    if let Some(frames) = cli.frames {
        app.add_plugins(SmokePlugin(Smoke {
            frames,
            screenshot: cli.screenshot.clone(),
            started: None,
            requested: false,
            contact_at: None,
        }));
    }
    let exit = app.run();
    if let Some(mut link) = app.world_mut().remove_resource::<Link>() {
        link.0.quit();
    }
    match exit {
        AppExit::Success => Ok(()),
        AppExit::Error(code) => std::process::exit(code.get().into()),
    }
}

/// egui draws the whole window on its own camera; the 3-D view is an image in its central panel.
fn egui_camera(mut commands: Commands, mut settings: ResMut<EguiGlobalSettings>) {
    settings.auto_create_primary_context = false;
    // No multisampling: egui antialiases its own shapes, and software rasterisers pay per sample.
    commands.spawn((PrimaryEguiContext, Camera2d, Msaa::Off));
}

/// The 3-D view's resolution and rate: the command line's, else full on a GPU, and half resolution at
/// 8 Hz on a software rasteriser.
fn choose_render_scale(
    mut scale: ResMut<RenderScale>,
    mut rate: ResMut<SceneRate>,
    cli: Res<SceneCli>,
    adapter: Option<Res<bevy::render::renderer::RenderAdapterInfo>>,
) {
    let software = adapter.is_some_and(|a| format!("{:?}", a.device_type) == "Cpu");
    scale.0 = Some(cli.render_scale.unwrap_or(if software { 0.5 } else { 1.0 }));
    *rate = SceneRate::new(match cli.scene_rate_hz {
        Some(hz) if hz > 0.0 => Some(hz),
        Some(_) => None,
        None => software.then_some(SOFTWARE_SCENE_RATE_HZ),
    });
}

#[derive(Resource)]
struct SceneCli {
    render_scale: Option<f32>,
    scene_rate_hz: Option<f64>,
    camera: CameraPreset,
}

/// The camera preset the command line asked for (the scene spawns the overview).
fn choose_camera(cli: Res<SceneCli>, mut cams: Query<&mut OrbitCamera, With<WorldCamera>>) {
    for mut orbit in &mut cams {
        *orbit = OrbitCamera::preset(cli.camera);
    }
}
