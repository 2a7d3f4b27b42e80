//! `relume`: the command-line program. For now `relume demo` loads the built-in scene a,
//! builds its BVH and prints scene statistics and ray throughput; bake, render and info come
//! with the cache and renderer.

use anyhow::Result;
use clap::{Parser, Subcommand};
use geometry::sampling::{Rng, uniform_sphere};
use geometry::{Bvh, Ray};
use glam::Vec3;
use rayon::prelude::*;
use std::time::Instant;

#[derive(Parser)]
#[command(name = "relume", version, about = "Interactive global illumination by extended irradiance caching")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Runs the main job on a built-in scene (no files needed).
    Demo {
        /// `builtin:cornell-spheres`, `builtin:cornell-dragon` or a .gltf/.glb path.
        #[arg(long, default_value = "builtin:cornell-spheres")]
        scene: String,
    },
}

fn main() {
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Demo { scene } => demo(&scene),
    };
    if let Err(e) = result {
        eprintln!("relume: {e:#}");
        std::process::exit(1);
    }
}

fn demo(spec: &str) -> Result<()> {
    let start = Instant::now();
    let (scene, report) = geometry::load_scene(spec)?;
    let load_ms = start.elapsed().as_secs_f64() * 1e3;
    for w in &report.warnings {
        eprintln!("warning: {w}");
    }
    let bvh = Bvh::build(&scene);
    let b = scene.bounds();
    println!("scene {} ({spec})", scene.name());
    println!("  triangles      {} ({} dropped as degenerate)", scene.n_triangles(), report.degenerate_triangles);
    println!("  materials      {}{}", scene.materials().len(), if scene.has_specular() { " (with specular)" } else { "" });
    println!("  area lights    {} emissive triangles, {:.2} W", scene.emitters().len(), scene.emitters().iter().map(|e| e.power().element_sum() / 3.0).sum::<f32>());
    println!("  punctual       {} lights", scene.lights.len());
    println!("  bounds         {:.4?} .. {:.4?} m", b.min, b.max);
    println!("  fingerprint    {:016x}", scene.fingerprint());
    println!("  load           {load_ms:.1} ms, BVH build {:.1} ms ({} nodes)", bvh.build_time().as_secs_f64() * 1e3, bvh.n_nodes());
    let rays: Vec<Ray> = (0..1_000_000u64)
        .map(|i| {
            let mut rng = Rng::for_index(1, i);
            let o = b.min + (b.max - b.min) * Vec3::new(rng.next_f32(), rng.next_f32(), rng.next_f32());
            Ray::new(o, uniform_sphere(rng.next_vec2()), f32::INFINITY)
        })
        .collect();
    let start = Instant::now();
    let hits = rays.par_iter().filter(|r| bvh.closest_hit(r).is_some()).count();
    let seconds = start.elapsed().as_secs_f64();
    println!(
        "  rays           {:.2} Mrays/s closest-hit, incoherent, {} threads ({:.1}% hit)",
        rays.len() as f64 / seconds / 1e6,
        rayon::current_num_threads(),
        100.0 * hits as f64 / rays.len() as f64
    );
    Ok(())
}
