//! `relume`: bake an extended irradiance cache offline, load it, and render frames while the
//! camera and the lights move.
//!
//! Every error a user can cause is one line on stderr and exit status 1; never a panic.

use anyhow::{Context, Result, bail};
use cache::{BakeParams, Cache};
use clap::{Args, Parser, Subcommand};
use geometry::{Bvh, Camera, Scene};
use render::{Exposure, FrameStats, RenderSettings, Renderer, Shots};
use std::path::{Path, PathBuf};
use std::time::Instant;

#[derive(Parser)]
#[command(name = "relume", version, about = "Interactive global illumination by extended irradiance caching")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Bakes the cache of a scene (placement + gathering; no lights needed) into a file.
    Bake {
        /// A .gltf/.glb path, or builtin:cornell-spheres, builtin:cornell-dragon or builtin:cornell-specular.
        scene: String,
        #[arg(short, long)]
        out: PathBuf,
        #[command(flatten)]
        bake: BakeArgs,
    },
    /// Loads a cache and renders frames: a shots file, a camera orbit or a light orbit.
    Render {
        scene: String,
        #[arg(long)]
        cache: PathBuf,
        #[command(flatten)]
        render: RenderArgs,
        /// A JSON shots file (see docs/SHOTS.md).
        #[arg(long, conflicts_with_all = ["orbit_camera", "orbit_light", "orbit_object"])]
        shots: Option<PathBuf>,
        /// N frames of the camera swinging around the scene.
        #[arg(long, conflicts_with_all = ["orbit_light", "orbit_object"])]
        orbit_camera: Option<usize>,
        /// N frames of a point light circling in the scene.
        #[arg(long, conflicts_with = "orbit_object")]
        orbit_light: Option<usize>,
        /// N frames of object NAME (its glTF node's name, or its index) turning once about the
        /// vertical axis through its centre, as on a turntable.
        #[arg(long, num_args = 2, value_names = ["NAME", "N"])]
        orbit_object: Option<Vec<String>>,
        /// Write per-frame statistics as JSON here.
        #[arg(long)]
        stats: Option<PathBuf>,
    },
    /// Opens a window: move the camera and the lights and watch global illumination follow
    /// (press F1 in the window for the keys; see docs/VIEWER.md).
    View {
        scene: String,
        #[arg(long)]
        cache: PathBuf,
        #[command(flatten)]
        view: ViewArgs,
    },
    /// Prints the header, parameters, counts and sizes of a cache file.
    Info { file: PathBuf },
    /// The README's main job: bakes (or reuses) a cache of the built-in scene a, renders a
    /// camera orbit and a light move, prints the paper's table 1 beside ours, writes PNGs.
    Demo {
        #[arg(long, default_value = "builtin:cornell-spheres")]
        scene: String,
        #[arg(long, default_value = "out")]
        out: PathBuf,
        /// Frames per move.
        #[arg(long, default_value_t = 8)]
        frames: usize,
        #[arg(long, default_value = "512x512")]
        size: String,
    },
}

#[derive(Args)]
struct BakeArgs {
    /// N, gather rays per cache point.
    #[arg(long, default_value_t = 200)]
    gather_rays: u32,
    /// Ward's error threshold a in the preprocess.
    #[arg(long)]
    error: Option<f32>,
    /// Ward's threshold when rendering (must be ≥ --error).
    #[arg(long)]
    render_error: Option<f32>,
    /// Seed points chosen automatically.
    #[arg(long)]
    seed_points: Option<u32>,
    /// Placement rays per seed point.
    #[arg(long)]
    seed_rays: Option<u32>,
    /// Do not gather extra cache points at the holes coverage finds.
    #[arg(long)]
    no_fill_holes: bool,
    /// R_k's lower clamp from the size of the objects near each point instead of the whole
    /// scene's (docs/CHOICES.md: "Local clamps").
    #[arg(long)]
    local_clamps: bool,
    /// Coverage sites sampled by area only, without one on every triangle.
    #[arg(long)]
    no_triangle_coverage: bool,
    /// Keep each point's gathered R_k instead of clamping it to its neighbours' plus their
    /// distance (docs/CHOICES.md: "Neighbour clamping").
    #[arg(long)]
    no_neighbour_clamping: bool,
}

impl BakeArgs {
    fn params(&self) -> Result<BakeParams> {
        let mut p = BakeParams { gather_rays: self.gather_rays, ..BakeParams::paper() };
        if let Some(a) = self.error {
            p.a_pre = a;
        }
        if let Some(a) = self.render_error {
            p.a_render = a;
        }
        if p.a_render < p.a_pre {
            p.a_render = p.a_pre;
        }
        if let Some(k) = self.seed_points {
            p.seed_points = k;
        }
        if let Some(m) = self.seed_rays {
            p.seed_rays = m;
        }
        p.fill_holes = !self.no_fill_holes;
        p.local_clamps = self.local_clamps;
        p.coverage_per_triangle = !self.no_triangle_coverage;
        p.neighbour_clamping = !self.no_neighbour_clamping;
        if !(p.gather_rays >= 1 && p.gather_rays <= 1 << 16) {
            bail!("--gather-rays must be between 1 and 65536");
        }
        if !(p.a_pre.is_finite() && p.a_pre > 0.0 && p.a_render.is_finite()) {
            bail!("--error must be a positive number");
        }
        Ok(p)
    }
}

#[derive(Args)]
struct ViewArgs {
    /// Image size WxH (the window opens at this size).
    #[arg(long, default_value = "512x512")]
    size: String,
    /// Where P (picture) and C (shots entry) write.
    #[arg(long, default_value = "out")]
    out: PathBuf,
    /// Exposure multiplier (default: automatic from the first frame, then kept).
    #[arg(long)]
    exposure: Option<f32>,
    /// Photons emitted for the photon map while anything moves; refinement at rest rebuilds
    /// it once with 4× as many.
    #[arg(long, default_value_t = 100_000)]
    photons: usize,
    /// Area-light shadow samples per pixel each refinement pass adds (the frame after a
    /// camera move traces one per 2×2 pixels).
    #[arg(long, default_value_t = 1)]
    area_samples: u32,
    /// Refinement at rest stops at this many samples per pixel (jittered sub-frames: the
    /// anti-aliased box filter, each adding area-light shadow samples).
    #[arg(long, default_value_t = 256)]
    max_spp: u32,
    /// Start with the overlay hidden (H toggles it).
    #[arg(long)]
    no_overlay: bool,
}

#[derive(Args)]
struct RenderArgs {
    /// Image size WxH.
    #[arg(long, default_value = "512x512")]
    size: String,
    /// Output directory for the frames.
    #[arg(long, default_value = "out")]
    out: PathBuf,
    /// Also write linear HDR OpenEXR frames.
    #[arg(long)]
    exr: bool,
    /// Exposure multiplier for the PNGs (default: automatic).
    #[arg(long)]
    exposure: Option<f32>,
    /// Photons emitted for a frame's photon map; a frame refined to more than 1 sample per
    /// pixel is lit from a map of 4× as many.
    #[arg(long, default_value_t = 100_000)]
    photons: usize,
    /// Samples per pixel of each frame written: jittered sub-frames averaged by a box filter
    /// (anti-aliasing), each adding `--area-samples` area-light shadow samples; 1 writes the
    /// frame as it looks right after a move.
    #[arg(long, default_value_t = 16)]
    spp: u32,
    /// Area-light shadow samples per pixel each sub-frame adds (area light itself is exact;
    /// the samples estimate its shadows).
    #[arg(long, default_value_t = 1)]
    area_samples: u32,
}

fn main() {
    if let Err(e) = geometry::process::cpu_supported() {
        eprintln!("error: {e}");
        std::process::exit(1);
    }
    geometry::process::keep_freed_memory();
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Bake { scene, out, bake } => bake_command(&scene, &out, &bake),
        Command::Render { scene, cache, render, shots, orbit_camera, orbit_light, orbit_object, stats } => {
            let orbits = Orbits { camera: orbit_camera, light: orbit_light, object: orbit_object };
            render_command(&scene, &cache, &render, shots.as_deref(), &orbits, stats.as_deref())
        }
        Command::View { scene, cache, view } => view_command(&scene, &cache, &view),
        Command::Info { file } => info_command(&file),
        Command::Demo { scene, out, frames, size } => demo_command(&scene, &out, frames, &size),
    };
    if let Err(e) = result {
        eprintln!("relume: {e:#}");
        std::process::exit(1);
    }
}

fn load_scene(spec: &str) -> Result<Scene> {
    let (scene, report) = geometry::load_scene(spec)?;
    for w in &report.warnings {
        eprintln!("warning: {w}");
    }
    if report.degenerate_triangles > 0 {
        eprintln!("note: {} degenerate triangles dropped", report.degenerate_triangles);
    }
    if scene.n_triangles() == 0 {
        bail!(
            "{spec}: the scene has no triangles (no meshes, or all of them degenerate): nothing to bake, render or view"
        );
    }
    Ok(scene)
}

fn parse_size(size: &str) -> Result<(u32, u32)> {
    let parse = || -> Option<(u32, u32)> {
        let (w, h) = size.split_once(['x', 'X'])?;
        let (w, h) = (w.trim().parse().ok()?, h.trim().parse().ok()?);
        (w > 0 && h > 0 && w <= 16384 && h <= 16384).then_some((w, h))
    };
    parse().with_context(|| format!("--size must be WxH with 1 ≤ W, H ≤ 16384, got \"{size}\""))
}

/// A progress bar on stderr for the bake's stages.
fn progress_bar() -> impl Fn(&str, usize, usize) + Sync {
    let bar = indicatif::ProgressBar::new(0);
    bar.set_style(
        indicatif::ProgressStyle::with_template("{msg:>14} [{bar:40}] {pos}/{len} candidates ({elapsed})")
            .expect("valid template")
            .progress_chars("=> "),
    );
    move |stage: &str, done: usize, total: usize| {
        if bar.message() != stage {
            bar.set_message(stage.to_owned());
            bar.reset();
        }
        bar.set_length(total as u64);
        bar.set_position(done as u64);
        if done == total {
            bar.tick();
        }
    }
}

fn bake(scene: &Scene, bvh: &Bvh, params: &BakeParams) -> Result<Cache> {
    let progress = progress_bar();
    Cache::bake(scene, bvh, params, &progress).context("bake failed")
}

fn print_bake(cache: &Cache, seconds: f64, file: &Path, bytes: u64) {
    let r = &cache.report;
    println!(
        "baked {} cache points ({} hit records, N = {}) in {seconds:.2} s → {} ({:.1} MB)",
        cache.n_points(),
        cache.hits().len(),
        cache.gather_rays(),
        file.display(),
        bytes as f64 / 1e6
    );
    println!(
        "  {} candidates from {} seed points, {} gathers ({} discarded), R clamped to min {} / max {}, holes {:.2}% (before filling {:.2}%)",
        r.placement.candidates,
        r.seed_points,
        r.placement.gathers,
        r.placement.discarded_gathers,
        r.placement.clamped_min,
        r.placement.clamped_max,
        100.0 * r.holes_fraction,
        100.0 * r.holes_before_fill
    );
}

fn bake_command(spec: &str, out: &Path, args: &BakeArgs) -> Result<()> {
    let params = args.params()?;
    let scene = load_scene(spec)?;
    let bvh = Bvh::build(&scene);
    let start = Instant::now();
    let cache = bake(&scene, &bvh, &params)?;
    let seconds = start.elapsed().as_secs_f64();
    let bytes = cache::file::save(&cache, &scene, out)?;
    print_bake(&cache, seconds, out, bytes);
    Ok(())
}

fn info_command(file: &Path) -> Result<()> {
    let info = cache::file::info(file)?;
    let p = &info.params;
    println!("{}: relume cache, format version {}", file.display(), info.version);
    println!("  scene fingerprint {:016x} ({} triangles)", info.fingerprint, info.n_triangles);
    println!(
        "  cache points {}, hit records {} (N = {}), sample points {}, index entries {}",
        info.n_points, info.n_hits, p.gather_rays, info.n_samples, info.n_index_entries
    );
    println!(
        "  parameters: a_pre {}, a_render {}, gather offset {:?}, rotated pattern {}, seed points {} × {} rays, R in [{}, {}] × extent (lower clamp local: {}), sample spacing {} × extent ({} finer levels), coverage {} by area (and one per triangle: {}), fill holes {}, neighbour clamping {}",
        p.a_pre,
        p.a_render,
        p.gather_offset,
        p.rotate_pattern,
        p.seed_points,
        p.seed_rays,
        p.r_min_fraction,
        p.r_max_fraction,
        p.local_clamps,
        p.sample_spacing_fraction,
        p.sample_levels,
        p.coverage_samples,
        p.coverage_per_triangle,
        p.fill_holes,
        p.neighbour_clamping
    );
    let r = &info.report;
    println!(
        "  bake: {:.2} s, {} gathers, holes {:.2}%",
        r.bake_seconds,
        r.placement.gathers,
        100.0 * r.holes_fraction
    );
    let mb = |b: u64| b as f64 / 1e6;
    println!(
        "  size {:.2} MB: points {:.2} MB, hit records {:.2} MB, samples {:.2} MB, index {:.2} MB",
        mb(info.file_bytes),
        mb(info.blob_bytes[0]),
        mb(info.blob_bytes[1]),
        mb(info.blob_bytes[2]),
        mb(info.blob_bytes[3])
    );
    Ok(())
}

/// The scene's first camera, or one that frames it from the side it is open to
/// ([`render::shots::default_camera`]).
fn initial_camera(scene: &Scene) -> Camera {
    if let Some(camera) = scene.cameras.first() {
        return camera.clone();
    }
    // `load_scene` refused scenes without triangles, so a default camera exists; the
    // fallback (at the origin, looking down −Z) is for an impossible case, not a panic.
    render::shots::default_camera(scene, &Bvh::build(scene)).unwrap_or_else(|| Camera {
        name: "default".into(),
        eye: glam::Vec3::Z,
        forward: -glam::Vec3::Z,
        up: glam::Vec3::Y,
        yfov: 40f32.to_radians(),
    })
}

fn settings(args: &RenderArgs) -> Result<RenderSettings> {
    let (width, height) = parse_size(&args.size)?;
    if args.spp == 0 {
        bail!("--spp must be at least 1");
    }
    // Every frame written is final: its holes are filled before it is (none stands in).
    let mut s = RenderSettings {
        width,
        height,
        area_light_samples: args.area_samples,
        defer_covered_holes: false,
        ..RenderSettings::default()
    };
    s.photons.emitted = args.photons;
    Ok(s)
}

fn exposure(args: &RenderArgs) -> Result<Exposure> {
    parse_exposure(args.exposure)
}

fn parse_exposure(exposure: Option<f32>) -> Result<Exposure> {
    match exposure {
        None => Ok(Exposure::Auto),
        Some(e) if e.is_finite() && e > 0.0 => Ok(Exposure::Fixed(e)),
        Some(e) => bail!("--exposure must be a positive number, got {e}"),
    }
}

fn create_dir(dir: &Path) -> Result<()> {
    std::fs::create_dir_all(dir).with_context(|| format!("cannot create output directory {}", dir.display()))
}

/// Renders `shots` and writes `prefix-NNN.png` (and `.exr`) into `out`, each frame refined
/// to `spp` samples per pixel first if given (otherwise as an interactive frame right after
/// the move). The exposure of the first frame is kept for all, so
/// brightness compares across frames.
fn render_shots(
    renderer: &mut Renderer,
    shots: &Shots,
    out: &Path,
    prefix: &str,
    exr: bool,
    exposure: Exposure,
    spp: Option<u32>,
) -> Result<Vec<FrameStats>> {
    let mut camera = initial_camera(renderer.scene());
    let mut lights = renderer.scene().lights().clone();
    let mut all = Vec::new();
    let mut fixed = None;
    for (i, shot) in shots.frames.iter().enumerate() {
        shot.apply(i, &mut camera, &mut lights)?;
        if !shot.objects.is_empty() {
            let mut poses = renderer.scene().poses();
            shot.apply_objects(i, renderer.scene(), &mut poses)?;
            let moved: Vec<(usize, geometry::Pose)> = poses
                .into_iter()
                .enumerate()
                .filter(|(o, pose)| renderer.scene().objects()[*o].pose != *pose)
                .collect();
            renderer.move_objects(&moved)?;
            if spp.is_none_or(|s| s <= 1) {
                // No pass at rest follows to place the points the move left wanting.
                renderer.fill_lost_cover();
            }
        }
        let mut stats = renderer.render(&camera, &lights)?;
        if let Some(spp) = spp {
            stats.refine_ms = renderer.refine_to(spp);
        }
        // A written frame of one sample per pixel gets its edges resolved, as a frame whose
        // view stays does.
        renderer.resolve_edges();
        let image = renderer.image();
        let exposure = *fixed.get_or_insert(Exposure::Fixed(image.exposure_scale(exposure)));
        let png = out.join(format!("{prefix}-{i:03}.png"));
        image.save_png(&png, exposure).with_context(|| format!("writing {}", png.display()))?;
        if exr {
            let path = out.join(format!("{prefix}-{i:03}.exr"));
            image.save_exr(&path).with_context(|| format!("writing {}", path.display()))?;
        }
        if image.pixels.iter().all(|p| p.max_element() <= 0.0) {
            eprintln!(
                "warning: frame {i} is black: the camera sees no lit surface (is it inside a closed object, behind the scene, or are the lights off?)"
            );
        }
        print_frame(&stats);
        all.push(stats);
    }
    Ok(all)
}

fn print_frame_header() {
    println!(
        "{:>5} {:<14} {:>9} {:>9} {:>9} {:>9} {:>9} {:>9} {:>9} {:>7} {:>7} {:>6} {:>8}",
        "frame",
        "change",
        "photons",
        "relight",
        "gbuffer",
        "direct",
        "indirect",
        "GI ms",
        "total ms",
        "used",
        "relit",
        "holes",
        "photons"
    );
}

fn print_frame(s: &FrameStats) {
    let change = s.change.map_or("-".to_owned(), |c| format!("{c:?}").to_lowercase());
    println!(
        "{:>5} {:<14} {:>9.1} {:>9.1} {:>9.1} {:>9.1} {:>9.1} {:>9.1} {:>9.1} {:>7} {:>7} {:>6} {:>8}",
        s.frame,
        change,
        s.photons_ms,
        s.relight_ms,
        s.gbuffer_ms,
        s.direct_ms,
        s.indirect_ms,
        s.gi_ms,
        s.total_ms,
        s.cache_points_used,
        s.cache_points_relit,
        s.holes_filled,
        s.photons_stored
    );
}

/// `relume render`'s generated shots.
struct Orbits {
    camera: Option<usize>,
    light: Option<usize>,
    /// NAME and N.
    object: Option<Vec<String>>,
}

fn render_command(
    spec: &str,
    cache_path: &Path,
    args: &RenderArgs,
    shots_path: Option<&Path>,
    orbits: &Orbits,
    stats_path: Option<&Path>,
) -> Result<()> {
    let settings = settings(args)?;
    let exposure = exposure(args)?;
    let scene = load_scene(spec)?;
    let (orbit_camera, orbit_light) = (orbits.camera, orbits.light);
    let shots = match (shots_path, orbit_camera, orbit_light) {
        (Some(path), _, _) => {
            let text =
                std::fs::read_to_string(path).with_context(|| format!("cannot read shots file {}", path.display()))?;
            Shots::parse(&text).with_context(|| format!("shots file {}", path.display()))?
        }
        (None, None, None) if orbits.object.is_some() => {
            let [name, n] = orbits.object.as_deref().unwrap_or_default() else {
                bail!("--orbit-object needs NAME and N");
            };
            let n: usize = n.parse().map_err(|_| anyhow::anyhow!("--orbit-object {name} {n}: N must be a number"))?;
            Shots::orbit_object(&scene, name, n).ok_or_else(|| {
                let names: Vec<&str> = scene.objects().iter().map(|o| o.name.as_str()).collect();
                anyhow::anyhow!(
                    "--orbit-object: the scene has no object \"{name}\" (its objects: {})",
                    names.join(", ")
                )
            })?
        }
        (None, Some(n), _) => Shots::orbit_camera(&scene, &initial_camera(&scene), n),
        (None, None, Some(n)) => Shots::orbit_light(&scene, n),
        (None, None, None) => Shots { frames: vec![render::Shot::default()] },
    };
    let start = Instant::now();
    let cache = cache::file::load(cache_path, &scene)?;
    println!(
        "loaded {} cache points from {} in {:.1} ms",
        cache.n_points(),
        cache_path.display(),
        start.elapsed().as_secs_f64() * 1e3
    );
    create_dir(&args.out)?;
    if let Some(path) = stats_path {
        // Fail before rendering if the statistics cannot be written.
        geometry::fs::write_atomic(path, b"[]")
            .with_context(|| format!("cannot write statistics to {}", path.display()))?;
    }
    let bvh = Bvh::build(&scene);
    let mut renderer = Renderer::new(scene, bvh, cache, settings)?;
    if renderer.scene().lights().is_empty()
        && renderer.scene().emitters().is_empty()
        && orbit_light.is_none()
        && shots.frames.iter().all(|s| s.lights.is_empty())
    {
        bail!("the scene has no light (add one in a shots file, or use --orbit-light)");
    }
    print_frame_header();
    let stats = render_shots(&mut renderer, &shots, &args.out, "frame", args.exr, exposure, Some(args.spp))?;
    if let Some(path) = stats_path {
        let json = serde_json::to_vec_pretty(&stats)?;
        geometry::fs::write_atomic(path, &json)
            .with_context(|| format!("cannot write statistics to {}", path.display()))?;
    }
    println!("wrote {} frames to {}", stats.len(), args.out.display());
    Ok(())
}

fn view_command(spec: &str, cache_path: &Path, args: &ViewArgs) -> Result<()> {
    let display = view::connect()?;
    let (width, height) = parse_size(&args.size)?;
    let exposure = match parse_exposure(args.exposure)? {
        Exposure::Fixed(e) => Some(e),
        Exposure::Auto => None,
    };
    if args.area_samples == 0 && args.max_spp > 0 {
        bail!("--area-samples must be at least 1 (refinement adds passes of that many)");
    }
    let scene = load_scene(spec)?;
    let cache = cache::file::load(cache_path, &scene)?;
    // A view full of holes must not stall a frame: at most 800 new cache points per pass
    // (docs/VIEWER.md says what that costs); refinement fills the rest.
    let mut settings = RenderSettings {
        width,
        height,
        area_light_samples: args.area_samples,
        max_new_points_per_pass: Some(800),
        ..RenderSettings::default()
    };
    settings.photons.emitted = args.photons;
    let camera = initial_camera(&scene);
    let n_scene_lights = scene.lights().len();
    let bvh = Bvh::build(&scene);
    let renderer = Renderer::new(scene, bvh, cache, settings)?;
    let options = view::ViewOptions {
        scene_name: spec.to_owned(),
        width,
        height,
        out: args.out.clone(),
        exposure,
        overlay: !args.no_overlay,
        max_spp: args.max_spp,
        n_scene_lights,
    };
    view::run(display, renderer, &camera, options)?;
    Ok(())
}

fn mean(values: impl Iterator<Item = f64>) -> f64 {
    let v: Vec<f64> = values.collect();
    if v.is_empty() { 0.0 } else { v.iter().sum::<f64>() / v.len() as f64 }
}

fn demo_command(spec: &str, out: &Path, frames: usize, size: &str) -> Result<()> {
    let (width, height) = parse_size(size)?;
    let frames = frames.max(2);
    let scene = load_scene(spec)?;
    let bvh = Bvh::build(&scene);
    create_dir(out)?;
    let name = spec.rsplit([':', '/']).next().unwrap_or("scene").trim_end_matches(".glb").trim_end_matches(".gltf");
    let cache_path = out.join(format!("{name}.relume"));
    let params = BakeParams::paper();
    // Reuse an earlier bake of the same scene with the same parameters.
    let cache = match cache::file::load(&cache_path, &scene) {
        Ok(cache) if *cache.params() == params => {
            println!("reusing {} ({} cache points)", cache_path.display(), cache.n_points());
            cache
        }
        _ => {
            let start = Instant::now();
            let cache = bake(&scene, &bvh, &params)?;
            let seconds = start.elapsed().as_secs_f64();
            let bytes = cache::file::save(&cache, &scene, &cache_path)?;
            print_bake(&cache, seconds, &cache_path, bytes);
            cache
        }
    };
    let settings = RenderSettings { width, height, ..RenderSettings::default() };
    let mut renderer = Renderer::new(scene, bvh, cache, settings)?;

    // A light to move: the scene's area light stays, a point light circles under it.
    let camera = initial_camera(renderer.scene());
    let light_moves = Shots::orbit_light(renderer.scene(), frames);
    let mut shots = Shots { frames: vec![light_moves.frames[0].clone()] };
    shots.frames.extend(Shots::orbit_camera(renderer.scene(), &camera, frames).frames);
    // Back to the start camera, then move the light.
    shots.frames.push(render::Shot {
        camera: Shots::orbit_camera(renderer.scene(), &camera, 1).frames[0].camera.clone().map(|mut c| {
            c.eye = camera.eye.to_array();
            c.target = (camera.eye + camera.forward).to_array();
            c
        }),
        ..Default::default()
    });
    shots.frames.extend(light_moves.frames[1..].iter().cloned());
    // Then the scene's last object (scene a's front sphere) slides aside and back.
    let objects = renderer.scene().objects();
    if objects.len() > 1 {
        let (o, pose) = (objects.len() - 1, objects[objects.len() - 1].pose);
        let step = 0.1 * renderer.scene().bounds().extent();
        for x in [0.5 * step, step, 0.0] {
            let translation = (pose.translation + glam::Vec3::new(x, 0.0, 0.0)).to_array();
            let spec = render::ObjectSpec { index: Some(o), translation: Some(translation), ..Default::default() };
            shots.frames.push(render::Shot { objects: vec![spec], ..Default::default() });
        }
    }
    print_frame_header();
    let stats = render_shots(&mut renderer, &shots, out, "demo", false, Exposure::Auto, None)?;

    let camera_frames: Vec<&FrameStats> = stats.iter().filter(|s| s.change == Some(render::Change::Camera)).collect();
    let light_frames: Vec<&FrameStats> = stats.iter().filter(|s| s.change == Some(render::Change::Lights)).collect();
    let (cam_gi, cam_total) =
        (mean(camera_frames.iter().map(|s| s.gi_ms)), mean(camera_frames.iter().map(|s| s.total_ms)));
    let (light_gi, light_total) =
        (mean(light_frames.iter().map(|s| s.gi_ms)), mean(light_frames.iter().map(|s| s.total_ms)));
    let threads = rayon::current_num_threads();
    println!();
    println!(
        "table 1 — mean global-illumination time per frame at {width}×{height} ({threads} threads; paper: 512×512 on a 2007 PC)"
    );
    println!("{:<22} {:>14} {:>14} {:>12} {:>12}", "", "camera moving", "light moving", "paper cam.", "paper light");
    let paper = render::paper::scene("a").expect("the paper's scene a");
    println!(
        "{:<22} {:>11.1} ms {:>11.1} ms {:>9} s {:>9} s",
        format!("scene {name}, GI"),
        cam_gi,
        light_gi,
        paper.camera_gi_s,
        paper.light_gi_s
    );
    println!("{:<22} {:>11.1} ms {:>11.1} ms", "  whole frame", cam_total, light_total);
    println!(
        "cache: {} points (paper's scene a: {}), N = {}; photons stored per light move: {}",
        renderer.cache().n_points(),
        paper.cache_points,
        renderer.cache().gather_rays(),
        stats.last().map_or(0, |s| s.photons_stored)
    );
    let moves: Vec<&FrameStats> = stats.iter().filter(|s| s.moved.is_some()).collect();
    if !moves.is_empty() {
        let moved: Vec<render::MoveReport> = moves.iter().filter_map(|s| s.moved).collect();
        println!(
            "object moves ({}: \"{}\"): update {:.1} ms + frame {:.1} ms, {:.1}% of the gather rays traced again",
            moves.len(),
            renderer.scene().objects().last().map_or("", |o| o.name.as_str()),
            mean(moved.iter().map(|m| m.update_ms)),
            mean(moves.iter().map(|s| s.total_ms)),
            100.0 * mean(moved.iter().map(|m| m.rays_retraced as f64 / m.rays_total.max(1) as f64)),
        );
    }
    println!("wrote {} frames to {}", stats.len(), out.display());
    Ok(())
}
