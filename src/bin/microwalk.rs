//! The `microwalk` command line.

use anyhow::Result;
use clap::{Parser, Subcommand};
use glam::Vec3;
use microwalk::embree::{Device, Geometry, GeometryKind, Ray, Scene};

#[derive(Parser)]
#[command(version, about = "Direct ray tracing of displacement-mapped triangles on Embree 4")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Print the linked Embree's version, check its ABI, and trace one plain triangle.
    Info,
}

fn main() -> Result<()> {
    match Cli::parse().command {
        Command::Info => info(),
    }
}

fn info() -> Result<()> {
    let device = Device::new()?;
    println!("Embree version {} ({})", device.version(), microwalk::embree_origin());
    let c = microwalk::ffi::abi::c_layout();
    let rust = microwalk::ffi::abi::rust_layout();
    let agree = c.iter().all(|e| rust.contains(e)) && c.len() == rust.len();
    println!(
        "ABI: {} layout figures checked, Rust and C {}",
        c.len(),
        if agree { "agree" } else { "DISAGREE" }
    );
    let mut scene = Scene::new(&device)?;
    let mut g = Geometry::new(&device, GeometryKind::Triangle)?;
    g.set_vertices(&[Vec3::ZERO, Vec3::X, Vec3::Y])?;
    g.set_triangles(&[[0, 1, 2]])?;
    scene.attach(g)?;
    scene.commit()?;
    let hit = scene.intersect1(&Ray::new(Vec3::new(0.25, 0.25, 1.0), -Vec3::Z));
    println!("one triangle, one ray: {hit:?}");
    println!("Embree memory: {} bytes", device.memory().current());
    anyhow::ensure!(agree, "the Rust bindings disagree with the C headers");
    Ok(())
}
