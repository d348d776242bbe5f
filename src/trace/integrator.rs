//! The unidirectional path tracer, Mitsuba 3's `path` integrator with every contribution
//! reported with its event string.
//!
//! Per sample: a camera ray; at every vertex, emission seen by BSDF sampling (MIS-weighted
//! against light sampling), next-event estimation towards one uniformly chosen light
//! (MIS-weighted, power heuristic), then BSDF sampling of the next direction and Russian
//! roulette after the `rr_depth`-th vertex (survival `min(max(β)·η², 0.95)`), as Mitsuba's. `max_depth` has Mitsuba's
//! meaning: 1 = emitters seen directly, 2 = direct lighting; -1 is capped at
//! [`HARD_MAX_DEPTH`](crate::trace::world::HARD_MAX_DEPTH).
//!
//! Events: each scattering vertex records the lobe that was sampled (`RD`, `RG`, `RS`, `TG`,
//! `TS`) with the shape's object label and the bsdf's material label. A contribution of a
//! light ends in `L` with the light's name, whether it was found by NEE or by a BSDF-sampled
//! ray hitting the emitter; the constant emitter's contributions (escaped rays and NEE
//! towards it) end in `B`.
//!
//! Next-event estimation through a BSDF with several non-delta lobes (plastic's diffuse
//! base, rough plastic's glossy coat and diffuse base, rough dielectric's reflection and
//! transmission) is split per lobe: one light sample, one shadow ray and one MIS weight (from
//! the whole BSDF's density), and one contribution per lobe carrying that lobe's share
//! `f_lobe·cos·Le·w/pdf` and that lobe's event. The shares sum to the unsplit estimate, so
//! the beauty is unchanged and every contribution has one true event.

use glam::Vec3;

use crate::event::Event;
use crate::trace::bsdf::{Frame, Lobe, MAX_NEE_LOBES};
use crate::trace::geometry::offset_origin;
use crate::trace::sampler::{PixelSeeds, Sampler};
use crate::trace::world::{Light, World, power_heuristic};

/// Receives the paths and contributions of one sample. `Prefix` is the sink's handle on a
/// path prefix (a trie node, DFA cursors, or nothing).
pub trait PathSink {
    type Prefix: Clone;
    /// The prefix `C` (the camera).
    fn camera(&mut self) -> Self::Prefix;
    /// `prefix` extended by the scattering event `e`. `key` identifies `e` among the
    /// world's events ([`World::scatter_key`], [`World::light_key`]): a cheap cache key.
    /// Must depend only on `prefix` and `e`: the tracer reuses a result for the same pair
    /// (next-event estimation's prefix of a lobe when BSDF sampling picks that lobe).
    fn extend(&mut self, prefix: &Self::Prefix, e: Event, key: u64) -> Self::Prefix;
    /// A contribution of the path `prefix` + `terminator` (`L` or `B`, identified by `key`).
    fn contribute(&mut self, prefix: &Self::Prefix, terminator: Event, key: u64, rgb: Vec3);
    /// A hint: `extend(prefix, e)` with `e`'s key `key` may follow soon, so the sink can
    /// start loading what it will look up. Changes nothing.
    fn prefetch(&mut self, _prefix: &Self::Prefix, _key: u64) {}
}

/// Counters of one render (summed over samples).
#[derive(Debug, Clone, Copy, Default)]
pub struct TraceStats {
    pub rays: u64,
    pub shadow_rays: u64,
    pub contributions: u64,
}

/// Sampler dimensions a path uses: the pixel jitter, then 6 per scattering vertex.
const DIMS_PER_VERTEX: u32 = 6;

/// Makes `seeds` the sampler seeds of pixel (`x`, `y`) for [`trace_sample`], with as many
/// dimensions cached as paths of `world.max_depth` use (at most 64).
pub fn pixel_seeds(world: &World, seed: u64, x: u32, y: u32, seeds: &mut PixelSeeds) {
    let vertices = (world.max_depth.max(1) - 1).min(16) as u32;
    let dims = (1 + DIMS_PER_VERTEX * vertices).min(64);
    seeds.fill(seed, y * world.camera.width + x, dims);
}

/// Traces sample `index` of pixel (`x`, `y`), whose sampler seeds are `seeds`
/// ([`pixel_seeds`]).
pub fn trace_sample<S: PathSink>(
    world: &World,
    seeds: &PixelSeeds,
    x: u32,
    y: u32,
    index: u32,
    sink: &mut S,
    stats: &mut TraceStats,
) {
    let mut rng = Sampler::with_seeds(seeds, index);
    let (jx, jy) = rng.next_2d();
    let (mut o, mut d, mut tmin, mut tmax) = world.camera.ray(x as f32 + jx, y as f32 + jy);
    let mut prefix = sink.camera();
    let mut beta = Vec3::ONE;
    let mut eta = 1.0f32;
    // The previous vertex's BSDF density of `d` (None: camera or a delta lobe).
    let mut prev_pdf: Option<f32> = None;
    let mut depth: i32 = 0;
    let max_depth = world.max_depth;
    if max_depth == 0 {
        return;
    }
    let contribute = |sink: &mut S, p: &S::Prefix, l: usize, v: Vec3, st: &mut TraceStats| {
        if v != Vec3::ZERO {
            st.contributions += 1;
            sink.contribute(p, world.light_event(l), World::light_key(l), v);
        }
    };
    loop {
        stats.rays += 1;
        let hit = world.geometry.intersect(o, d, tmin, tmax);
        let Some(hit) = hit else {
            // Escaped: the environment, if any.
            if let Some(l) = world.env
                && !(depth == 0 && world.hide_emitters)
                && let Light::Constant { radiance } = world.lights[l]
            {
                let w = match prev_pdf {
                    Some(p) => power_heuristic(p, world.env_pdf()),
                    None => 1.0,
                };
                contribute(sink, &prefix, l, beta * radiance * w, stats);
            }
            break;
        };
        // Emission at the hit.
        if !(depth == 0 && world.hide_emitters)
            && let Some((l, le)) = world.emitted(&hit, d)
        {
            let w = match prev_pdf {
                Some(p) => power_heuristic(p, world.area_light_pdf(l, &hit, d)),
                None => 1.0,
            };
            contribute(sink, &prefix, l, beta * le * w, stats);
        }
        if depth + 1 >= max_depth {
            break;
        }
        let shape = hit.shape as usize;
        let bsdf = &world.bsdfs[world.shape_bsdf[shape]];
        if !bsdf.has_delta_only() {
            for &lobe in bsdf.nee_lobes() {
                sink.prefetch(&prefix, World::scatter_key(shape, lobe));
            }
        }
        // Mitsuba orients the shading frame by ∂p/∂u; only anisotropic BSDFs can tell.
        let frame = if bsdf.is_anisotropic() {
            Frame::from_normal_tangent(hit.ns, hit.dpdu)
        } else {
            Frame::from_normal(hit.ns)
        };
        let wo = frame.to_local(-d);

        // Next-event estimation, split per lobe. The prefixes it extends are kept: BSDF
        // sampling below extends by one of the same lobes most of the time.
        let mut extended: [Option<(Lobe, S::Prefix)>; MAX_NEE_LOBES] = Default::default();
        let u_pick = rng.next_1d();
        let u_light = rng.next_2d();
        let u_tri = rng.next_1d();
        if !bsdf.has_delta_only()
            && let Some((l, ls)) = world.sample_light(hit.p, u_pick, u_light, u_tri)
        {
            let wi = frame.to_local(ls.wi);
            // Each lobe's share of f·|cos θ|, evaluated once (they sum to `Bsdf::eval`).
            let lobes = bsdf.nee_lobes();
            let mut f = [Vec3::ZERO; MAX_NEE_LOBES];
            for (fl, &lobe) in f.iter_mut().zip(lobes) {
                *fl = bsdf.eval_lobe(lobe, wo, wi);
            }
            if f.iter().any(|&fl| fl != Vec3::ZERO) {
                stats.shadow_rays += 1;
                let origin = offset_origin(hit.p, hit.ng, ls.wi);
                // Aimed from the pushed origin at the sampled point itself: a ray parallel to
                // `wi` from there would cross a light seen at a grazing angle before its
                // point, and the light would shadow itself.
                let (dir, reach) = if ls.dist.is_finite() {
                    let to = hit.p + ls.wi * ls.dist - origin;
                    let len = to.length();
                    if len > 0.0 {
                        (to / len, len * (1.0 - 1e-4))
                    } else {
                        (ls.wi, 0.0)
                    }
                } else {
                    (ls.wi, f32::INFINITY)
                };
                if !world.geometry.occluded(origin, dir, 0.0, reach) {
                    let w = if ls.delta {
                        1.0
                    } else {
                        power_heuristic(ls.pdf, bsdf.pdf(wo, wi))
                    };
                    let scale = beta * ls.radiance * (w / ls.pdf);
                    for ((&lobe, &fl), slot) in lobes.iter().zip(&f).zip(&mut extended) {
                        if fl != Vec3::ZERO {
                            let p = sink.extend(
                                &prefix,
                                world.scatter_event(shape, lobe),
                                World::scatter_key(shape, lobe),
                            );
                            contribute(sink, &p, l, scale * fl, stats);
                            *slot = Some((lobe, p));
                        }
                    }
                }
            }
        }

        // BSDF sampling.
        let u_lobe = rng.next_1d();
        let (u0, u1) = rng.next_2d();
        let Some(s) = bsdf.sample(wo, u_lobe, glam::Vec2::new(u0, u1)) else {
            break;
        };
        let wi = frame.to_world(s.wi).normalize();
        // Extending a prefix by an event is a pure function of the two, so the prefix next-
        // event estimation made for this lobe is the one this would make.
        let reused = extended
            .iter_mut()
            .find_map(|x| x.take_if(|(lobe, _)| *lobe == s.lobe))
            .map(|(_, p)| p);
        prefix = match reused {
            Some(p) => p,
            None => sink.extend(
                &prefix,
                world.scatter_event(shape, s.lobe),
                World::scatter_key(shape, s.lobe),
            ),
        };
        beta *= s.weight;
        eta *= s.eta;
        prev_pdf = if s.lobe.is_delta() {
            None
        } else {
            Some(bsdf.pdf(wo, s.wi))
        };
        o = offset_origin(hit.p, hit.ng, wi);
        d = wi;
        tmin = 0.0;
        tmax = f32::INFINITY;

        let beta_max = beta.max_element();
        // NaN throughput (a broken material) ends the path too.
        if beta_max.is_nan() || beta_max <= 0.0 {
            break;
        }
        let u_rr = rng.next_1d();
        // As Mitsuba 3's `path`: the vertex just finished is counted before the test, so
        // roulette starts after the `rr_depth`-th vertex.
        depth += 1;
        if depth >= world.rr_depth {
            let q = (beta_max * eta * eta).min(0.95);
            beta /= q;
            if u_rr >= q {
                break;
            }
        }
    }
}
