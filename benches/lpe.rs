//! LPE compiler benchmarks: compile time for all presets at once, and match throughput per
//! distinct event string for 1 and 32 expressions (whole-string matching and the trie walk
//! the evaluator uses, where each event is stepped once for all strings sharing a prefix).
//!
//! Run: `cargo bench --bench lpe`. The corpus is a deterministic set of distinct random
//! paths over a Cornell-box-like alphabet.

use std::collections::HashMap;
use std::hint::black_box;

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use pathlog::event::{Alphabet, Event, EventType, LightId, MaterialId, ObjectId, Scatter};
use pathlog::lpe::{self, CompileOptions, Dialect, LpeSet, LpeSpec, presets};

/// A small xorshift generator: the corpus must not depend on a crate's RNG algorithm.
struct Rng(u64);
impl Rng {
    fn next(&mut self) -> u64 {
        self.0 ^= self.0 << 13;
        self.0 ^= self.0 >> 7;
        self.0 ^= self.0 << 17;
        self.0
    }
    fn below(&mut self, n: u64) -> u64 {
        self.next() % n
    }
}

fn alphabet() -> Alphabet {
    let mut a = Alphabet::new();
    for o in [
        "floor",
        "ceiling",
        "back",
        "left",
        "right",
        "tall_box",
        "short_box",
        "glass",
        "lamp",
    ] {
        a.objects.intern(o);
    }
    for m in ["white", "red", "green", "glass", "emitter", "coat"] {
        a.materials.intern(m);
    }
    for l in ["key", "fill", "rim"] {
        a.lights.intern(l);
    }
    a
}

/// Distinct random complete paths, 1–8 scattering events.
fn corpus(n: usize) -> Vec<Vec<Event>> {
    let kinds = [
        (EventType::Reflect, Scatter::Diffuse),
        (EventType::Reflect, Scatter::Diffuse),
        (EventType::Reflect, Scatter::Diffuse),
        (EventType::Reflect, Scatter::Glossy),
        (EventType::Reflect, Scatter::Singular),
        (EventType::Transmit, Scatter::Singular),
        (EventType::Transmit, Scatter::Glossy),
        (EventType::Transmit, Scatter::Diffuse),
        (EventType::Volume, Scatter::Diffuse),
    ];
    let mut rng = Rng(0x9e37_79b9_7f4a_7c15);
    let mut seen = HashMap::new();
    let mut out = Vec::new();
    while out.len() < n {
        let mut p = vec![Event::camera()];
        let depth = 1 + rng.below(8) as usize;
        for _ in 0..depth {
            let (ty, sc) = kinds[rng.below(kinds.len() as u64) as usize];
            let mut e = Event::new(ty, sc);
            e.object = Some(ObjectId(rng.below(9) as u32));
            e.material = Some(MaterialId(rng.below(5) as u32));
            if rng.below(10) == 0 {
                e.lobe = Some(MaterialId(5));
            }
            p.push(e);
        }
        p.push(match rng.below(10) {
            0 => Event::background(),
            1 => {
                let mut e = Event::new(EventType::Emissive, Scatter::None);
                e.object = Some(ObjectId(8));
                e.material = Some(MaterialId(4));
                e
            }
            _ => Event::light(Some(LightId(rng.below(3) as u32))),
        });
        if seen.insert(p.clone(), ()).is_none() {
            out.push(p);
        }
    }
    out
}

/// Every preset (parameterised ones with scene labels), padded to `n` with label queries.
fn specs(n: usize) -> Vec<LpeSpec> {
    let mut texts: Vec<(String, String)> = Vec::new();
    for p in presets::all() {
        let arg = match p.params.len() {
            0 => String::new(),
            1 if p.template.contains("'m{X}'") => ":red".into(),
            1 => ":floor".into(),
            _ => ":floor,back".into(),
        };
        let r = presets::resolve(&format!("{}{arg}", p.name)).expect("preset resolves");
        texts.push((r.name, r.expr));
    }
    for o in [
        "floor",
        "ceiling",
        "back",
        "left",
        "right",
        "tall_box",
        "short_box",
    ] {
        texts.push((format!("on_{o}"), format!("C<RD'{o}'>.*L")));
    }
    texts.truncate(n);
    texts
        .into_iter()
        .map(|(name, text)| LpeSpec {
            name,
            expr: lpe::parse::parse(&text, Dialect::VRay)
                .expect("bench expressions parse")
                .expr,
            lights: None,
        })
        .collect()
}

/// A prefix trie of the corpus, parent before child: (parent index or usize::MAX, event,
/// whether a path ends here).
fn trie(paths: &[Vec<Event>]) -> Vec<(usize, Event, bool)> {
    let mut nodes: Vec<(usize, Event, bool)> = Vec::new();
    let mut index: HashMap<(usize, Event), usize> = HashMap::new();
    for p in paths {
        let mut parent = usize::MAX;
        for (i, e) in p.iter().enumerate() {
            let id = *index.entry((parent, *e)).or_insert_with(|| {
                nodes.push((parent, *e, false));
                nodes.len() - 1
            });
            if i + 1 == p.len() {
                nodes[id].2 = true;
            }
            parent = id;
        }
    }
    nodes
}

fn bench(c: &mut Criterion) {
    let a = alphabet();
    let all = specs(usize::MAX);
    let opts = CompileOptions::default();
    let mut g = c.benchmark_group("compile");
    g.sample_size(10);
    let ps: Vec<LpeSpec> = all.iter().take(presets::all().len()).cloned().collect();
    g.bench_function(format!("all_{}_presets", ps.len()), |b| {
        b.iter(|| black_box(LpeSet::compile(&ps, &a, &opts).expect("compiles")))
    });
    let no_lint = CompileOptions {
        lint: false,
        ..CompileOptions::default()
    };
    g.bench_function(format!("all_{}_presets_no_lint", ps.len()), |b| {
        b.iter(|| black_box(LpeSet::compile(&ps, &a, &no_lint).expect("compiles")))
    });
    g.finish();

    let paths = corpus(20_000);
    let nodes = trie(&paths);
    for n in [1usize, 32] {
        let ps: Vec<LpeSpec> = if n == 1 {
            specs(usize::MAX)
                .into_iter()
                .filter(|s| s.name == "gi")
                .collect()
        } else {
            specs(n)
        };
        assert_eq!(ps.len(), n);
        let set = LpeSet::compile(&ps, &a, &opts).expect("compiles").set;
        let stats = set.dfa_stats();
        eprintln!(
            "{n} expression(s): {} DFA(s), {} states, {} bytes; corpus {} strings, trie {} nodes",
            stats.len(),
            stats.iter().map(|d| d.states).sum::<usize>(),
            stats.iter().map(|d| d.memory_bytes).sum::<usize>(),
            paths.len(),
            nodes.len()
        );
        let mut g = c.benchmark_group(format!("match_{n}_expr"));
        g.throughput(Throughput::Elements(paths.len() as u64));
        g.sample_size(20);
        g.bench_function("whole_strings", |b| {
            b.iter(|| {
                let mut hits = 0usize;
                for p in &paths {
                    hits += set.matches(p).iter().filter(|&&m| m).count();
                }
                black_box(hits)
            })
        });
        g.bench_function("trie_walk", |b| {
            let mut cursors = Vec::with_capacity(nodes.len());
            let mut out = Vec::new();
            b.iter(|| {
                cursors.clear();
                let mut hits = 0usize;
                for (parent, e, end) in &nodes {
                    let mut cur = if *parent == usize::MAX {
                        set.start()
                    } else {
                        let c: &lpe::Cursor = &cursors[*parent];
                        c.clone()
                    };
                    set.step(&mut cur, e);
                    if *end {
                        set.accepted_into(&cur, Some(e), &mut out);
                        hits += out.iter().filter(|&&m| m).count();
                    }
                    cursors.push(cur);
                }
                black_box(hits)
            })
        });
        g.finish();
    }
}

criterion_group!(benches, bench);
criterion_main!(benches);
