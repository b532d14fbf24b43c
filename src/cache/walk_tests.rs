//! The height cache holds exactly the walk's heights, whatever its limit and however many
//! threads share it: every value read through it is bit-identical to
//! `DisplacedMesh::displaced`, it never holds more than its limit, and the walk's hits do not
//! depend on it.

use std::sync::Arc;

use crate::cache::Lookup;
use crate::displacement::{Builtin, Displacement};
use crate::embree::Device;
use crate::lab::compare::walk_scene;
use crate::lab::{rays, scenes};
use crate::mesh::DisplacedMesh;
use crate::patch::Patch;
use rayon::prelude::*;

/// Every walked region of patch `top` with its tile, as the walk names them.
fn walked_regions<D: Displacement>(mesh: &DisplacedMesh<D>, top: u32) -> Vec<(Patch, Option<u64>)> {
    fn visit<D: Displacement>(
        mesh: &DisplacedMesh<D>,
        top: u32,
        region: Patch,
        depth: u32,
        index: usize,
        out: &mut Vec<(Patch, Option<u64>)>,
    ) {
        if mesh.splits(&region) {
            for (c, child) in region.children().into_iter().enumerate() {
                visit(mesh, top, child, depth + 1, 4 * index + c, out);
            }
        } else {
            out.push((region, mesh.tile(top, depth, index, &region)));
        }
    }
    let mut out = Vec::new();
    visit(mesh, top, mesh.patch(top), 0, 0, &mut out);
    out
}

/// Many threads read random tiles through a cache of `limit` bytes and check every height
/// against `displaced`; returns how many lookups the cache answered (hit, filled, or declined
/// to keep: all but those of a tile another thread was filling).
fn hammer<D: Displacement>(mesh: &DisplacedMesh<D>, limit: usize, lookups: usize) -> u64 {
    let patches = mesh.patch_count();
    let served: u64 = (0..8u64)
        .into_par_iter()
        .map(|thread| {
            let mut x = 0x2545_f491_4f6c_dd1d ^ (thread + 1).wrapping_mul(0x9e37_79b9_7f4a_7c15);
            let mut next = move || {
                x ^= x << 13;
                x ^= x >> 7;
                x ^= x << 17;
                x
            };
            let mut served = 0;
            let mut out = vec![0.0f32; 153];
            for _ in 0..lookups {
                // Half the lookups among a few hot patches, half anywhere.
                let r = next();
                let top = if r % 2 == 0 {
                    (r >> 8) as u32 % 8
                } else {
                    (r >> 8) as u32 % patches
                };
                // Patches that do not split are walked whole, not cached where they are large.
                let regions: Vec<_> = walked_regions(mesh, top)
                    .into_iter()
                    .filter_map(|(r, t)| Some((r, t?)))
                    .collect();
                if regions.is_empty() {
                    assert!(mesh.patch(top).m > crate::mesh::MAX_TILE_CELLS);
                    served += 1;
                    continue;
                }
                let (region, tile) = regions[(next() % regions.len() as u64) as usize];
                let corners = mesh.base_corners(region.prim);
                let out = &mut out[..region.vertex_count()];
                match mesh.tile_heights(&corners, &region, tile, out) {
                    Lookup::Hit | Lookup::Filled => {
                        served += 1;
                        region.for_each_vertex(|i, g| {
                            let want = mesh.displaced(&corners, &g).height;
                            assert_eq!(
                                out[i].to_bits(),
                                want.to_bits(),
                                "vertex {g:?} of tile {tile} (limit {limit})"
                            );
                        });
                    }
                    Lookup::Declined => served += 1,
                    Lookup::Busy => {}
                }
            }
            served
        })
        .sum();
    let stats = mesh.cache_stats();
    assert!(stats.bytes <= limit as u64, "limit {limit}: {stats:?}");
    assert!(stats.hits + stats.misses <= 8 * lookups as u64, "{stats:?}");
    served
}

#[test]
fn tiles_hold_the_walks_heights_under_contention_and_tiny_limits() {
    let spec = scenes::terrain(8);
    // N = 64 (tiles are patches) and N = 320 (tiles are the hierarchy's leaves, of 10 cells
    // a side: leaves of 12 or 16 are traced two levels down, from tiles of their own).
    for (n, patches) in [(64, None), (320, Some(8))] {
        for limit in [8 << 10, 64 << 10, 64 << 20] {
            let mesh = build(&spec, n, patches).with_cache_bytes(limit);
            assert!(walked_regions(&mesh, 0).iter().all(|(_, t)| t.is_some()));
            assert_eq!(mesh.splits(&mesh.patch(0)), n > 64);
            let lookups = 3000;
            let served = hammer(&mesh, limit, lookups);
            // Lookups of a tile another thread is filling (or, with a tiny limit, of one whose
            // slot it shares) are the only ones not answered.
            assert!(
                served * 4 >= 8 * lookups as u64 * 3,
                "N={n} limit {limit}: {served} served"
            );
            let s = mesh.cache_stats();
            assert!(s.hits > 0, "N={n} limit {limit}: {s:?}");
            if limit == 64 << 20 {
                // Nothing is evicted: every tile missed once at most, by each thread that
                // found it being filled.
                assert!(s.misses <= 8 * mesh.patch_count() as u64 * 64, "{s:?}");
            }
        }
    }
}

#[test]
fn no_cache_computes_every_tile() {
    let spec = scenes::terrain(8);
    let mesh = DisplacedMesh::new(spec.mesh, 64, spec.displacement)
        .unwrap()
        .with_cache_bytes(0);
    let patch = mesh.patch(0);
    assert_eq!(mesh.tile(0, 0, 0, &patch), None);
    assert_eq!(mesh.cache_stats(), Default::default());
}

/// `spec` at resolution `n` with `patches` a side (`None`: the automatic choice).
fn build(spec: &scenes::SceneSpec, n: u32, patches: Option<u32>) -> DisplacedMesh<Builtin> {
    let b = DisplacedMesh::builder(spec.mesh.clone(), spec.displacement.clone()).resolution(n);
    match patches {
        Some(p) => b.patches(p),
        None => b,
    }
    .build()
    .unwrap()
}

/// A flat square of `quads` quads a side displaced by the terrain's fbm: the walk traces
/// every triangle (the built-in terrain's twisting walls send its triangles to the general
/// route).
fn flat(quads: u32) -> scenes::SceneSpec {
    let mut spec = scenes::terrain(1);
    spec.mesh = scenes::flat_grid(quads);
    spec
}

#[test]
fn bounds_blocks_hold_what_the_walk_computes() {
    // One and two cached levels below patches of 64 and 32 cells a side.
    for (spec, n, p) in [
        (flat(2), 64, 1),
        (scenes::sphere(0), 64, 2),
        (flat(1), 128, 2),
    ] {
        for limit in [1 << 20, 0] {
            let mesh = build(&spec, n, Some(p)).with_cache_bytes(limit);
            for top in 0..mesh.patch_count() {
                let patch = mesh.patch(top);
                assert!(mesh.splits(&patch));
                let c = mesh.base_corners(patch.prim);
                // Depth first as the walk goes: each child within its parent's bounds.
                let mut stack = vec![(patch, mesh.patch_bounds(top), 0u32, 0usize)];
                let mut seen = 0;
                while let Some((region, bounds, depth, index)) = stack.pop() {
                    let group = mesh.children_bounds(&c, &region, bounds);
                    for (k, child) in region.children().into_iter().enumerate() {
                        if mesh.cache_slot(top, depth, index, k).is_none() {
                            continue;
                        }
                        let lazy = group[k];
                        assert!(bounds[0] <= lazy[0] && lazy[1] <= bounds[1]);
                        let cached = mesh.cached_child_bounds(top, depth, index).map(|b| b[k]);
                        assert_eq!(cached.is_some(), limit > 0);
                        if let Some(b) = cached {
                            assert_eq!(b.map(f32::to_bits), lazy.map(f32::to_bits));
                        }
                        // They contain every height of the child.
                        child.for_each_vertex(|_, g| {
                            let h = mesh.displaced(&c, &g).height;
                            assert!(lazy[0] <= h && h <= lazy[1], "{h} outside {lazy:?}");
                        });
                        stack.push((child, lazy, depth + 1, 4 * index + k));
                        seen += 1;
                    }
                }
                let levels = crate::patch::split_levels(patch.m).min(crate::patch::CACHED_LEVELS);
                assert_eq!(seen, crate::patch::cached_per_patch(levels));
            }
            let s = mesh.cache_stats();
            assert!(s.bytes <= limit as u64, "{s:?}");
        }
    }
}

#[test]
fn walk_hits_do_not_depend_on_the_cache() {
    let device = Device::new().unwrap();
    for (spec, n, patches) in [
        // The general route (terrain), tiles of whole patches and of leaves (sphere).
        (scenes::terrain(8), 64, None),
        (scenes::sphere(1), 256, None),
        // Bounds blocks of two levels below each patch, and of one.
        (flat(4), 64, Some(1)),
        (scenes::sphere(1), 64, Some(2)),
    ] {
        let base = build(&spec, n, patches);
        if spec.name != "terrain" {
            assert_eq!(base.stats().walk, base.triangle_count() as u64);
        }
        let rays = rays::random_rays(&base, 12_000, 11);
        let mut results = Vec::new();
        for limit in [0, 16 << 10, 1 << 20, 256 << 20] {
            let mesh = Arc::new(build(&spec, n, patches).with_cache_bytes(limit));
            let scene = walk_scene(&device, &mesh).unwrap();
            // Twice: the second pass reads what the first one cached.
            for _ in 0..2 {
                let hits: Vec<_> = rays
                    .par_iter()
                    .map(|r| {
                        scene
                            .intersect1(r)
                            .map(|h| (h.t.to_bits(), h.u.to_bits(), h.v.to_bits(), h.prim_id))
                    })
                    .collect();
                results.push((limit, hits));
            }
            let s = mesh.cache_stats();
            assert!(s.bytes <= limit as u64, "{s:?}");
            if limit > 0 {
                assert!(s.hits > 0 && s.misses > 0, "N={n} limit {limit}: {s:?}");
            }
        }
        let (_, reference) = &results[0];
        assert!(reference.iter().filter(|h| h.is_some()).count() > 3_000);
        for (limit, hits) in &results[1..] {
            let differ = hits.iter().zip(reference).filter(|(a, b)| a != b).count();
            assert_eq!(
                differ, 0,
                "N={n}: {differ} hits differ with a cache of {limit} bytes"
            );
        }
    }
}
