//! The path dictionary: a prefix trie of events.
//!
//! Node 0 is the root, the empty path; every other node is `(parent, event)`, and a
//! contribution refers to the node of its whole event string (prefix + terminator).
//!
//! While rendering, [`TrieBuilder`] hands out ids in whatever order threads arrive. When the
//! log is finished, [`TrieBuilder::finish`] renumbers the nodes in depth-first preorder with
//! children ordered by event, so the final ids depend only on the set of paths — not on the
//! thread count — and every subtree (every set of paths sharing a prefix) is one contiguous
//! id range `node..subtree_end(node)`.

use std::sync::atomic::{AtomicU32, AtomicU64, Ordering};
use std::sync::{Mutex, RwLock};

use rayon::prelude::*;

use crate::event::{
    Alphabet, Event, EventString, EventType, LightId, MaterialId, ObjectId, Scatter, is_valid_kind,
};
use crate::log::error::{LogError, LogErrorKind};

/// A trie node id. In a finished log, ids are in depth-first preorder.
///
/// **An id carries no owner: it is only meaningful for the [`TrieBuilder`] (or the
/// [`LogWriter`](crate::log::LogWriter)'s trie, or the finished trie) that made it.** An id
/// from another builder — one cached from a previous writer, say — is usually also a valid
/// id of this one, of some other path: nothing can detect the mix-up, and the light is
/// logged under the wrong path. Make ids anew for every writer.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, serde::Serialize)]
pub struct NodeId(pub u32);

impl NodeId {
    /// The root: the empty path.
    pub const ROOT: NodeId = NodeId(0);

    pub fn index(self) -> usize {
        self.0 as usize
    }
}

/// [`PathTrie::shapes`]: the root (the empty path).
pub const SHAPE_ROOT: u8 = 0;
/// [`PathTrie::shapes`]: `C` and scattering events, a proper prefix of complete paths.
pub const SHAPE_PREFIX: u8 = 1;
/// [`PathTrie::shapes`]: a complete path (`C`, scattering events, one terminator).
pub const SHAPE_COMPLETE: u8 = 2;
/// [`PathTrie::shapes`]: no prefix of a complete path.
pub const SHAPE_BAD: u8 = 3;

/// The shape of a node of event type `ty` whose parent has shape `parent`, or why it is
/// no prefix of a complete path (its parent is not [`SHAPE_BAD`]).
pub(crate) fn shape_step(parent: u8, ty: EventType) -> Result<u8, &'static str> {
    match (parent, ty) {
        (SHAPE_ROOT, EventType::Camera) => Ok(SHAPE_PREFIX),
        (SHAPE_ROOT, _) => Err("a path begins with the camera event C"),
        (SHAPE_PREFIX, EventType::Camera) => Err("the camera event C only begins a path"),
        (SHAPE_PREFIX, t) if t.is_terminator() => Ok(SHAPE_COMPLETE),
        (SHAPE_PREFIX, _) => Ok(SHAPE_PREFIX),
        (SHAPE_COMPLETE, _) => Err("its parent ends a path (L, O or B); nothing may follow it"),
        _ => Err("its parent is no prefix of a complete path"),
    }
}

/// Shards of the builder's shared node map (for [`TrieBuilder::child_key`]).
const SHARD_BITS: u32 = 4;
const SHARDS: usize = 1 << SHARD_BITS;

/// Builder ids are handed out in chunks of this many: chunk `c` holds the ids
/// `1 + c·CHUNK_IDS ..= (c + 1)·CHUNK_IDS` (id 0 is the root), and whoever took the chunk (a
/// shard of the shared map, or one [`LocalTrie`]) numbers its nodes from its start, so making
/// a node touches no counter shared by all threads.
const CHUNK_IDS: u32 = 1 << 10;

/// Chunks that fit below `u32::MAX` (reserved: "no node").
const MAX_CHUNKS: u64 = (u32::MAX as u64 - 1) / CHUNK_IDS as u64;

/// An event interned by one [`TrieBuilder`] ([`TrieBuilder::intern`]): a small id that
/// stands for one distinct [`Event`] in that builder, so a renderer can look children up by
/// (node, key) without hashing or comparing whole events.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct EventKey(pub u32);

/// A per-thread cache of trie lookups for [`TrieBuilder::child_cached`]. It holds at most
/// `capacity` entries (cleared when full), so its memory stays bounded.
#[derive(Debug)]
pub struct TrieCache {
    map: rustc_hash::FxHashMap<(u32, Event), u32>,
    capacity: usize,
}

impl TrieCache {
    pub fn new(capacity: usize) -> TrieCache {
        TrieCache {
            map: Default::default(),
            capacity: capacity.max(1),
        }
    }
}

impl Default for TrieCache {
    /// 65,536 entries (a few MiB).
    fn default() -> Self {
        TrieCache::new(1 << 16)
    }
}

/// Builds the trie concurrently, in either of two ways (both may be used in one builder):
///
/// The [`NodeId`]s it hands out are only meaningful for this builder: never give them to
/// another builder (or writer), where they name other paths without any error.
///
/// - **Shared**: any number of threads call [`TrieBuilder::child`] (or
///   [`TrieBuilder::intern`] once per distinct event and then [`TrieBuilder::child_key`]);
///   one node per distinct path, behind sharded locks.
/// - **Per thread**: each render thread takes a [`LocalTrie`] ([`TrieBuilder::local`]) and
///   extends its paths through it, without locks or shared memory. Two handles (or a handle
///   and the shared map) may make two nodes for one path; [`TrieBuilder::finish`] merges
///   them into one, so the finished trie and its numbering are the same either way.
pub struct TrieBuilder {
    shards: Vec<ShardLock>,
    /// Read-locked for lookups, so threads calling [`TrieBuilder::child`] do not queue on it;
    /// write-locked only to add a new event.
    events: RwLock<EventTable>,
    /// `events.len()`, readable without its lock (checks keys given to `child_key`).
    n_events: AtomicU32,
    /// Chunks of ids handed out so far.
    next_chunk: AtomicU32,
    /// Nodes made by the shared map and by [`LocalTrie`]s already dropped (not the root).
    made: AtomicU64,
    /// The chunks of dropped [`LocalTrie`]s.
    returned: Mutex<Vec<Chunk>>,
}

/// The distinct events seen so far; an [`EventKey`] indexes `events`.
#[derive(Default)]
struct EventTable {
    keys: rustc_hash::FxHashMap<Event, u32>,
    events: Vec<Event>,
}

/// A chunk of builder ids and the (parent, event key) of the nodes made in it so far.
#[derive(Debug)]
struct Chunk {
    index: u32,
    nodes: Vec<(u32, u32)>,
}

impl Chunk {
    fn next_id(&self) -> u32 {
        1 + self.index * CHUNK_IDS + self.nodes.len() as u32
    }

    fn is_full(&self) -> bool {
        self.nodes.len() as u32 == CHUNK_IDS
    }
}

/// The nodes whose (parent, event key) hash to one shard; one lock covers a lookup and a
/// creation.
#[derive(Default)]
struct Shard {
    /// `parent << 32 | event key` → node.
    map: rustc_hash::FxHashMap<u64, u32>,
    /// The chunk this shard numbers its nodes from, then the full ones.
    chunk: Option<Chunk>,
    full: Vec<Chunk>,
}

/// A shard's lock on cache lines of its own: threads working on different shards do not
/// invalidate each other's lines.
#[repr(align(128))]
struct ShardLock {
    lock: Mutex<Shard>,
}

/// Which builder ids had been handed out at one moment ([`TrieBuilder::ids`]): the ids of
/// the chunks taken so far. An id inside a taken chunk may still be unmade (a chunk is
/// filled one node at a time); [`LogWriter::finish`](crate::log::LogWriter::finish) refuses
/// a log whose blocks hold such an id.
#[derive(Debug, Clone, Copy)]
pub struct BuilderIds {
    chunks: u32,
}

impl BuilderIds {
    /// Whether `id` is the root or in a chunk taken by the time of the snapshot.
    #[inline]
    pub fn contains(&self, id: u32) -> bool {
        id < self.bound()
    }

    /// One more than the largest id that can have been handed out: the size of an array
    /// indexed by builder id.
    #[inline]
    pub fn bound(&self) -> u32 {
        1 + self.chunks * CHUNK_IDS
    }
}

impl Default for TrieBuilder {
    fn default() -> Self {
        Self::new()
    }
}

fn lock<T>(m: &Mutex<T>) -> std::sync::MutexGuard<'_, T> {
    // A panic in another thread while holding the lock leaves consistent data (every
    // critical section is a single insert), so poisoning is not fatal.
    m.lock().unwrap_or_else(|e| e.into_inner())
}

/// Fibonacci hashing of a (node, key) tag.
#[inline(always)]
fn spread(tag: u64) -> u64 {
    tag.wrapping_mul(0x9E37_79B9_7F4A_7C15)
}

impl TrieBuilder {
    pub fn new() -> TrieBuilder {
        TrieBuilder {
            shards: (0..SHARDS)
                .map(|_| ShardLock {
                    lock: Mutex::new(Shard::default()),
                })
                .collect(),
            events: RwLock::new(EventTable::default()),
            n_events: AtomicU32::new(0),
            next_chunk: AtomicU32::new(0),
            made: AtomicU64::new(0),
            returned: Mutex::new(Vec::new()),
        }
    }

    fn new_chunk(&self) -> Chunk {
        let index = self.next_chunk.fetch_add(1, Ordering::Relaxed);
        assert!(u64::from(index) < MAX_CHUNKS, "more than 2^32 trie nodes");
        Chunk {
            index,
            nodes: Vec::with_capacity(CHUNK_IDS as usize),
        }
    }

    /// The key of `event` in this builder, the same for every call with an equal event.
    /// Thread-safe; a known event costs a read lock and one hash lookup, a new one a write
    /// lock.
    pub fn intern(&self, event: Event) -> EventKey {
        // Poisoning leaves consistent data here too (one insert per write section).
        let known = self
            .events
            .read()
            .unwrap_or_else(|e| e.into_inner())
            .keys
            .get(&event)
            .copied();
        if let Some(k) = known {
            return EventKey(k);
        }
        let mut table = self.events.write().unwrap_or_else(|e| e.into_inner());
        let EventTable { keys, events } = &mut *table;
        let key = *keys.entry(event).or_insert_with(|| {
            let k = u32::try_from(events.len()).expect("fewer than 2^32 distinct events");
            events.push(event);
            self.n_events.store(k + 1, Ordering::Release);
            k
        });
        EventKey(key)
    }

    fn check_key(&self, key: EventKey) {
        assert!(
            key.0 < self.n_events.load(Ordering::Acquire),
            "event key {} was not made by this trie builder",
            key.0
        );
    }

    /// The child of `parent` by `event`, created if new. Thread-safe.
    pub fn child(&self, parent: NodeId, event: Event) -> NodeId {
        self.child_key(parent, self.intern(event))
    }

    /// The child of `parent` by the event whose key is `key` (from this builder's
    /// [`TrieBuilder::intern`]), created if new. Thread-safe. `parent` must be a node this
    /// builder made (or the root); a child of any other id is not reachable from the root, and
    /// a [`LogWriter`](crate::log::LogWriter) refuses to finish a log that has one.
    ///
    /// # Panics
    /// If `key` was not made by this builder.
    pub fn child_key(&self, parent: NodeId, key: EventKey) -> NodeId {
        let tag = u64::from(parent.0) << 32 | u64::from(key.0);
        // Fibonacci hashing's high bits pick the shard; the shard's map hashes the tag again.
        let shard = &self.shards[(spread(tag) >> (64 - SHARD_BITS)) as usize];
        let mut guard = lock(&shard.lock);
        let Shard { map, chunk, full } = &mut *guard;
        // One probe for both the lookup and the insertion of a new node.
        let id = *map.entry(tag).or_insert_with(|| {
            self.check_key(key);
            if chunk.as_ref().is_none_or(Chunk::is_full) {
                full.extend(chunk.replace(self.new_chunk()));
            }
            let c = chunk.as_mut().expect("a chunk with room");
            let id = c.next_id();
            c.nodes.push((parent.0, key.0));
            self.made.fetch_add(1, Ordering::Relaxed);
            id
        });
        NodeId(id)
    }

    /// Like [`TrieBuilder::child`], consulting a per-thread `cache` first: a render thread
    /// that keeps one [`TrieCache`] avoids the shared lock for every path it has seen.
    pub fn child_cached(&self, cache: &mut TrieCache, parent: NodeId, event: Event) -> NodeId {
        if let Some(&id) = cache.map.get(&(parent.0, event)) {
            return NodeId(id);
        }
        let id = self.child(parent, event);
        if cache.map.len() >= cache.capacity {
            cache.map.clear();
        }
        cache.map.insert((parent.0, event), id.0);
        id
    }

    /// The node of a whole event string, created if new.
    pub fn path(&self, events: &[Event]) -> NodeId {
        events
            .iter()
            .fold(NodeId::ROOT, |node, e| self.child(node, *e))
    }

    /// A per-thread handle that makes nodes without locks (see [`LocalTrie`]).
    pub fn local(&self) -> LocalTrie<'_> {
        LocalTrie::new(self)
    }

    /// Number of nodes made so far, the root included: by the shared map and by the
    /// [`LocalTrie`]s already dropped (a live handle's nodes count once it is dropped). Two
    /// nodes made for one path count twice.
    pub fn len(&self) -> usize {
        1 + self.made.load(Ordering::Relaxed) as usize
    }

    /// Which builder ids can exist now (see [`BuilderIds`]).
    pub fn ids(&self) -> BuilderIds {
        BuilderIds {
            chunks: self.next_chunk.load(Ordering::Acquire),
        }
    }

    pub fn is_empty(&self) -> bool {
        self.len() <= 1
    }

    /// Renumbers in depth-first preorder (children by event order). Returns the finished
    /// trie and the map from builder ids to final ids: `u32::MAX` for ids never made and for
    /// nodes not reachable from the root (made with a parent id this builder never made).
    /// Nodes made twice for one path (by two [`LocalTrie`]s) get the same final id.
    pub fn finish(self) -> (PathTrie, Vec<u32>) {
        let mut f = self.finish_checked();
        let perm = std::mem::take(&mut f.perm);
        (f.into_trie(), perm)
    }

    /// [`TrieBuilder::finish`], also counting the nodes that are not reachable from the root.
    ///
    /// A [`LocalTrie`] of this builder that was leaked (`mem::forget`) never gave its nodes
    /// back: they count as never made.
    pub fn finish_checked(self) -> FinishedTrie {
        let chunks = self.next_chunk.load(Ordering::Acquire);
        let n = (1 + u64::from(chunks) * u64::from(CHUNK_IDS)) as usize;
        let table = self.events.into_inner().unwrap_or_else(|e| e.into_inner());
        // Each key's rank in event order: siblings sorted by rank are sorted by event.
        let mut by_event: Vec<u32> = (0..table.events.len() as u32).collect();
        by_event.sort_unstable_by_key(|&k| table.events[k as usize]);
        let mut rank = vec![0u32; table.events.len()];
        for (r, &k) in by_event.iter().enumerate() {
            rank[k as usize] = r as u32;
        }
        // Every chunk, and how many of its ids were made.
        let mut all: Vec<Chunk> = Vec::new();
        for shard in self.shards {
            let shard = shard.lock.into_inner().unwrap_or_else(|e| e.into_inner());
            all.extend(shard.chunk);
            all.extend(shard.full);
        }
        all.extend(
            self.returned
                .into_inner()
                .unwrap_or_else(|e| e.into_inner()),
        );
        let mut filled = vec![0u32; chunks as usize];
        for c in &all {
            filled[c.index as usize] = c.nodes.len() as u32;
        }
        let made = 1 + all.iter().map(|c| c.nodes.len()).sum::<usize>();
        // A parent that is not a node (an id this builder never made) leaves its child
        // unreachable: it gets no final id.
        let real = |p: u32| {
            p == 0 || {
                let (c, k) = ((p - 1) / CHUNK_IDS, (p - 1) % CHUNK_IDS);
                filled.get(c as usize).is_some_and(|&f| k < f)
            }
        };
        // Children lists in one array (`kids[first[p]..first[p + 1]]` are `p`'s), each entry
        // `rank << 32 | id`, each list sorted (by event, then id): counted, then placed with
        // `first[p + 1]` as `p`'s cursor, which ends where `p + 1`'s list starts, then sorted.
        // Both passes run in parallel over ranges of parents: each task reads every node and
        // writes only its parents' counts and lists.
        let step = n
            .div_ceil(rayon::current_num_threads().clamp(1, MAX_LIST_TASKS))
            .max(1);
        let in_range = |parent: u32, p0: usize, len: usize| {
            (parent as usize).wrapping_sub(p0) < len && real(parent)
        };
        let mut first = vec![0u32; n + 1];
        first[1..]
            .par_chunks_mut(step)
            .enumerate()
            .for_each(|(t, counts)| {
                let p0 = t * step;
                for c in &all {
                    for &(parent, _) in &c.nodes {
                        if in_range(parent, p0, counts.len()) {
                            counts[parent as usize - p0] += 1;
                        }
                    }
                }
            });
        let mut at = 0u32;
        for f in first.iter_mut() {
            let count = *f;
            *f = at;
            at += count;
        }
        // Now `first[p + 1]` is where `p`'s list starts; placing advances it to its end.
        let mut kids = vec![0u64; at as usize];
        {
            let list_start = |p: usize| if p < n { first[p + 1] } else { at } as usize;
            let bounds: Vec<usize> = (0..n.div_ceil(step) + 1)
                .map(|t| list_start((t * step).min(n)))
                .collect();
            let mut pieces = Vec::with_capacity(bounds.len());
            let mut rest: &mut [u64] = &mut kids;
            for (t, cursors) in first[1..].chunks_mut(step).enumerate() {
                let (head, tail) = rest.split_at_mut(bounds[t + 1] - bounds[t]);
                rest = tail;
                pieces.push((t * step, cursors, head, bounds[t]));
            }
            pieces
                .into_par_iter()
                .for_each(|(p0, cursors, lists, base)| {
                    for c in &all {
                        let start = 1 + c.index * CHUNK_IDS;
                        for (k, &(parent, key)) in c.nodes.iter().enumerate() {
                            if in_range(parent, p0, cursors.len()) {
                                let cursor = &mut cursors[parent as usize - p0];
                                lists[*cursor as usize - base] = u64::from(rank[key as usize])
                                    << 32
                                    | u64::from(start + k as u32);
                                *cursor += 1;
                            }
                        }
                    }
                    // The cursors are now the lists' ends: each list runs from the one before.
                    let mut from = 0;
                    for &end in cursors.iter() {
                        let to = end as usize - base;
                        let list = &mut lists[from..to];
                        if list.len() > 1 {
                            list.sort_unstable();
                        }
                        from = to;
                    }
                });
        }
        drop(all);
        let first = first;
        let is_terminal: Vec<bool> = by_event
            .iter()
            .map(|&k| table.events[k as usize].ty.is_terminator())
            .collect();
        let walk = Walk {
            kids: &kids,
            first: &first,
            is_terminal: &is_terminal,
        };
        // Depth-first over groups of builder ids that stand for one path (usually one id;
        // more where several handles made the same path). The top levels are walked here;
        // each group at depth `SPLIT_DEPTH` is a subtree walked on its own, in parallel, and
        // numbered after the fact from the sizes of the subtrees before it.
        let top = walk.top(SPLIT_DEPTH);
        let subs: Vec<Subtree> = top
            .tasks
            .par_iter()
            .map(|&(members, rank)| walk.subtree(&top.members[members.0..members.1], rank))
            .collect();
        let mut perm = vec![u32::MAX; n];
        let mut parents = Vec::with_capacity(made);
        let mut ranks = Vec::with_capacity(made);
        let mut terminals = 0usize;
        let mut reached = 0usize;
        let mut final_of = vec![u32::MAX; top.entries.len()];
        for (e, entry) in top.entries.iter().enumerate() {
            let new = parents.len() as u32;
            final_of[e] = new;
            let parent = entry.parent.map_or(u32::MAX, |p| final_of[p as usize]);
            match entry.task {
                None => {
                    let (r, (m0, m1)) = (entry.rank, entry.members);
                    for &m in &top.members[m0..m1] {
                        perm[m as usize] = new;
                    }
                    reached += m1 - m0;
                    parents.push(parent);
                    ranks.push(r);
                    terminals += usize::from(is_terminal.get(r as usize) == Some(&true));
                }
                Some(t) => {
                    let sub = &subs[t as usize];
                    parents.push(parent);
                    parents.extend(sub.parents[1..].iter().map(|&p| new + p));
                    ranks.extend_from_slice(&sub.ranks);
                    for &(m, local) in &sub.perm {
                        perm[m as usize] = new + local;
                    }
                    reached += sub.perm.len();
                    terminals += sub.terminals;
                }
            }
        }
        drop(subs);
        let events = by_event.iter().map(|&k| table.events[k as usize]).collect();
        FinishedTrie {
            parents,
            ranks,
            events,
            terminals,
            perm,
            unreachable: made - reached,
        }
    }
}

/// What [`TrieBuilder::finish_checked`] returns: the finished trie in a compact form (per
/// node its parent and the rank of its event among the distinct events), which encodes
/// straight to the log's trie section, and the renumbering.
#[derive(Debug)]
pub struct FinishedTrie {
    /// Per final id, its parent's (`u32::MAX` for the root): `parents[i] < i`.
    pub parents: Vec<u32>,
    /// Per final id, its event's index in `events` (`u32::MAX` for the root).
    pub ranks: Vec<u32>,
    /// The distinct events, in event order.
    pub events: Vec<Event>,
    /// Nodes that end a path.
    pub terminals: usize,
    /// Builder id → final id (`u32::MAX`: never made, or not reachable).
    pub perm: Vec<u32>,
    /// Nodes made whose parent chain does not reach the root.
    pub unreachable: usize,
}

/// The root's kind byte and label slots in the trie section.
const ROOT_COLUMNS: (u8, [u32; 4]) = (0xFF, [0; 4]);

/// An event's kind byte (`type << 3 | scattering`) and its object, material, lobe and light
/// slots (`id + 1`, 0 = none) in the trie section.
fn event_columns(e: &Event) -> (u8, [u32; 4]) {
    let slot = |v: Option<u32>| v.map_or(0, |x| x + 1);
    (
        ((e.ty as u8) << 3) | e.scatter as u8,
        [
            slot(e.object.map(|v| v.0)),
            slot(e.material.map(|v| v.0)),
            slot(e.lobe.map(|v| v.0)),
            slot(e.light.map(|v| v.0)),
        ],
    )
}

/// The trie section's raw bytes ([`PathTrie::encode`]) of `parents` and each node's
/// [`event_columns`], handed to `emit` in order a piece at a time (at most 64 KiB each; on
/// little-endian machines the parents column as it is in memory). Stops at `emit`'s first
/// error.
fn emit_columns<E>(
    parents: &[u32],
    columns: impl Fn(usize) -> (u8, [u32; 4]),
    mut emit: impl FnMut(&[u8]) -> Result<(), E>,
) -> Result<(), E> {
    const PIECE: usize = 1 << 16;
    let mut buf: Vec<u8> = Vec::with_capacity(PIECE);
    for c in parents.chunks(PIECE / 4) {
        if cfg!(target_endian = "little") {
            emit(bytemuck::cast_slice(c))?;
        } else {
            buf.clear();
            buf.extend(c.iter().flat_map(|p| p.to_le_bytes()));
            emit(&buf)?;
        }
    }
    let n = parents.len();
    for start in (0..n).step_by(PIECE) {
        buf.clear();
        buf.extend((start..(start + PIECE).min(n)).map(|i| columns(i).0));
        emit(&buf)?;
    }
    // The four label columns, one after the other.
    for slot in 0..4 {
        for start in (0..n).step_by(PIECE / 4) {
            buf.clear();
            buf.extend(
                (start..(start + PIECE / 4).min(n)).flat_map(|i| columns(i).1[slot].to_le_bytes()),
            );
            emit(&buf)?;
        }
    }
    Ok(())
}

/// [`emit_columns`] into one buffer.
fn encode_columns(parents: &[u32], columns: impl Fn(usize) -> (u8, [u32; 4])) -> Vec<u8> {
    let mut out = Vec::with_capacity(parents.len() * 21);
    emit_columns(parents, columns, |b| {
        out.extend_from_slice(b);
        Ok::<(), std::convert::Infallible>(())
    })
    .unwrap_or_else(|never| match never {});
    out
}

/// At most this many tasks build the finish's children lists (each reads every node).
const MAX_LIST_TASKS: usize = 8;

/// Depth (root 0, camera 1) of the groups whose subtrees the finish walks in parallel.
const SPLIT_DEPTH: u32 = 3;

/// The finish's children lists: `kids[first[p]..first[p + 1]]` are builder id `p`'s, each
/// `rank << 32 | id`, sorted.
struct Walk<'a> {
    kids: &'a [u64],
    first: &'a [u32],
    is_terminal: &'a [bool],
}

/// The top levels of the preorder: entries (nodes, or whole subtrees to walk apart).
struct Top {
    entries: Vec<TopEntry>,
    /// Builder ids of the entries' and tasks' groups.
    members: Vec<u32>,
    /// Per subtree task: its group's range in `members`, and its rank.
    tasks: Vec<((usize, usize), u32)>,
}

struct TopEntry {
    /// The parent's entry (`None` for the root).
    parent: Option<u32>,
    rank: u32,
    members: (usize, usize),
    /// A subtree task instead of one node.
    task: Option<u32>,
}

/// A subtree walked on its own: local ids in preorder from 0 (its root, whose parent entry
/// is a placeholder), parents local.
#[derive(Default)]
struct Subtree {
    parents: Vec<u32>,
    ranks: Vec<u32>,
    /// (builder id, local id).
    perm: Vec<(u32, u32)>,
    terminals: usize,
}

impl Walk<'_> {
    fn list(&self, p: u32) -> &[u64] {
        &self.kids[self.first[p as usize] as usize..self.first[p as usize + 1] as usize]
    }

    /// Pushes the children groups of the group `members` on `stack` (the smallest event on
    /// top) and their members on `pending`; `tag` goes with each.
    fn push_children<T: Copy>(
        &self,
        members: &[u32],
        tag: T,
        gathered: &mut Vec<u64>,
        stack: &mut Vec<(u32, T, u32)>,
        pending: &mut Vec<u32>,
    ) {
        let list: &[u64] = if let [m] = members {
            self.list(*m)
        } else {
            gathered.clear();
            for &m in members {
                gathered.extend_from_slice(self.list(m));
            }
            gathered.sort_unstable();
            gathered
        };
        let mut j = list.len();
        while j > 0 {
            let r = list[j - 1] >> 32;
            let mut i = j - 1;
            while i > 0 && list[i - 1] >> 32 == r {
                i -= 1;
            }
            pending.extend(list[i..j].iter().map(|&k| k as u32));
            stack.push((r as u32, tag, (j - i) as u32));
            j = i;
        }
    }

    /// The preorder down to depth `split`, whose groups become subtree tasks.
    fn top(&self, split: u32) -> Top {
        let mut top = Top {
            entries: Vec::new(),
            members: Vec::new(),
            tasks: Vec::new(),
        };
        // (rank, (parent entry, depth), members)
        let mut stack: Vec<(u32, (u32, u32), u32)> = Vec::new();
        let mut pending = Vec::new();
        let mut gathered = Vec::new();
        top.entries.push(TopEntry {
            parent: None,
            rank: u32::MAX,
            members: (0, 1),
            task: None,
        });
        top.members.push(0);
        self.push_children(&[0], (0, 1), &mut gathered, &mut stack, &mut pending);
        while let Some((rank, (parent, depth), len)) = stack.pop() {
            let at = pending.len() - len as usize;
            let m0 = top.members.len();
            top.members.extend_from_slice(&pending[at..]);
            pending.truncate(at);
            let members = (m0, top.members.len());
            let e = top.entries.len() as u32;
            let task = (depth >= split).then(|| {
                top.tasks.push((members, rank));
                top.tasks.len() as u32 - 1
            });
            top.entries.push(TopEntry {
                parent: Some(parent),
                rank,
                members,
                task,
            });
            if task.is_none() {
                let group = top.members[m0..].to_vec();
                self.push_children(
                    &group,
                    (e, depth + 1),
                    &mut gathered,
                    &mut stack,
                    &mut pending,
                );
            }
        }
        top
    }

    /// The subtree of the group `root` (event rank `rank`), numbered from 0.
    fn subtree(&self, root: &[u32], rank: u32) -> Subtree {
        let mut sub = Subtree::default();
        let mut stack: Vec<(u32, u32, u32)> = vec![(rank, u32::MAX, root.len() as u32)];
        let mut pending: Vec<u32> = root.to_vec();
        let mut gathered = Vec::new();
        let mut members = Vec::new();
        while let Some((r, parent, len)) = stack.pop() {
            let at = pending.len() - len as usize;
            members.clear();
            members.extend_from_slice(&pending[at..]);
            pending.truncate(at);
            let new = sub.parents.len() as u32;
            sub.perm.extend(members.iter().map(|&m| (m, new)));
            sub.parents.push(parent);
            sub.ranks.push(r);
            sub.terminals += usize::from(self.is_terminal[r as usize]);
            self.push_children(&members, new, &mut gathered, &mut stack, &mut pending);
        }
        sub
    }
}

impl FinishedTrie {
    pub fn len(&self) -> usize {
        self.parents.len()
    }

    pub fn is_empty(&self) -> bool {
        self.parents.len() <= 1
    }

    /// The event of node `i` (`None` for the root).
    pub fn event(&self, i: usize) -> Option<&Event> {
        self.events.get(*self.ranks.get(i)? as usize)
    }

    /// The whole event string of node `n`, camera first.
    pub fn event_string(&self, n: NodeId) -> EventString {
        let mut out = Vec::new();
        let mut cur = n.index();
        while let Some(e) = self.event(cur) {
            out.push(*e);
            cur = self.parents[cur] as usize;
        }
        out.reverse();
        EventString(out)
    }

    /// Each node's [`event_columns`], from the distinct events' (computed once).
    fn columns(&self) -> impl Fn(usize) -> (u8, [u32; 4]) + '_ {
        let per_event: Vec<(u8, [u32; 4])> = self.events.iter().map(event_columns).collect();
        move |i| {
            per_event
                .get(self.ranks[i] as usize)
                .copied()
                .unwrap_or(ROOT_COLUMNS)
        }
    }

    /// The same bytes as [`PathTrie::encode`] of [`FinishedTrie::into_trie`], from
    /// per-event column values.
    pub fn encode(&self) -> Vec<u8> {
        encode_columns(&self.parents, self.columns())
    }

    /// The bytes of [`FinishedTrie::encode`], handed to `emit` in order a piece at a time
    /// (at most 64 KiB each), so a writer can checksum and write the section without
    /// holding it all. Stops at `emit`'s first error.
    pub fn emit_encoded<E>(&self, emit: impl FnMut(&[u8]) -> Result<(), E>) -> Result<(), E> {
        emit_columns(&self.parents, self.columns(), emit)
    }

    /// The finished trie as a [`PathTrie`].
    pub fn into_trie(self) -> PathTrie {
        let events = self
            .ranks
            .iter()
            .map(|&r| {
                self.events
                    .get(r as usize)
                    .copied()
                    .unwrap_or(Event::camera())
            })
            .collect();
        PathTrie::from_columns(self.parents, events)
    }
}

/// One thread's handle on a [`TrieBuilder`] ([`TrieBuilder::local`]): it finds and makes
/// nodes without locks and without touching memory other threads write, so a render thread
/// can call it at every path vertex.
///
/// It holds every node it made or found in one open-addressing table of (parent, event key)
/// → node, so within one handle a path has one node id; ids come from chunks of the
/// builder's id space taken one at a time. Another handle (or the shared
/// [`TrieBuilder::child`]) may make its own node for the same path: `finish` merges them.
/// Hence: **all the contributions of one pixel must use nodes of one handle** (or only the
/// shared map's) — a pixel holding two node ids of one path is refused by
/// [`LogWriter::finish`](crate::log::LogWriter::finish). The handle's nodes join the
/// builder when it is dropped.
pub struct LocalTrie<'a> {
    builder: &'a TrieBuilder,
    /// `parent << 32 | key` → child; `EMPTY` tags are free. A power of two in length, at
    /// most half full.
    slots: Vec<Slot>,
    /// `64 - log2(slots.len())`: the hash's high bits pick a slot.
    shift: u32,
    chunk: Chunk,
    full: Vec<Chunk>,
    made: u64,
    /// Events interned through [`LocalTrie::child`], so it takes no lock once warm.
    keys: rustc_hash::FxHashMap<Event, EventKey>,
}

#[derive(Clone, Copy)]
struct Slot {
    tag: u64,
    child: u32,
}

impl std::fmt::Debug for LocalTrie<'_> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("LocalTrie")
            .field("made", &self.made)
            .finish()
    }
}

impl<'a> LocalTrie<'a> {
    const EMPTY: u64 = u64::MAX;
    const INITIAL_SLOTS_LOG2: u32 = 12;

    fn new(builder: &'a TrieBuilder) -> LocalTrie<'a> {
        LocalTrie {
            builder,
            slots: vec![
                Slot {
                    tag: Self::EMPTY,
                    child: 0
                };
                1 << Self::INITIAL_SLOTS_LOG2
            ],
            shift: 64 - Self::INITIAL_SLOTS_LOG2,
            chunk: builder.new_chunk(),
            full: Vec::new(),
            made: 0,
            keys: Default::default(),
        }
    }

    /// The builder this handle makes nodes for.
    pub fn builder(&self) -> &'a TrieBuilder {
        self.builder
    }

    /// The key of `event` ([`TrieBuilder::intern`]), remembered by this handle.
    pub fn intern(&mut self, event: Event) -> EventKey {
        if let Some(&k) = self.keys.get(&event) {
            return k;
        }
        let k = self.builder.intern(event);
        self.keys.insert(event, k);
        k
    }

    /// The child of `parent` by `event`, made if this handle has not seen it.
    pub fn child(&mut self, parent: NodeId, event: Event) -> NodeId {
        let key = self.intern(event);
        self.child_key(parent, key)
    }

    /// The child of `parent` by the event whose key is `key` (from this builder's
    /// [`TrieBuilder::intern`] or [`LocalTrie::intern`]), made if this handle has not seen
    /// it: one hash and usually one cache line.
    ///
    /// # Panics
    /// If `key` was not made by this builder.
    #[inline]
    pub fn child_key(&mut self, parent: NodeId, key: EventKey) -> NodeId {
        let tag = u64::from(parent.0) << 32 | u64::from(key.0);
        match self.probe(tag) {
            Ok(child) => child,
            Err(free) => self.make(free, tag, parent, key),
        }
    }

    /// The child of `parent` by `key` if this handle has it (nothing is made).
    #[inline]
    pub fn get(&self, parent: NodeId, key: EventKey) -> Option<NodeId> {
        self.probe(u64::from(parent.0) << 32 | u64::from(key.0))
            .ok()
    }

    /// The child whose tag is `tag`, or the free slot where it would go.
    #[inline(always)]
    fn probe(&self, tag: u64) -> Result<NodeId, usize> {
        let mask = self.slots.len() - 1;
        let mut i = (spread(tag) >> self.shift) as usize;
        loop {
            let s = self.slots[i & mask];
            if s.tag == Self::EMPTY {
                return Err(i & mask);
            }
            if s.tag == tag {
                return Ok(NodeId(s.child));
            }
            i += 1;
        }
    }

    /// Starts loading the table entry of (`parent`, `key`) into the cache, for a lookup
    /// soon after: a renderer that knows the next event before it knows whether it will
    /// need the node (before tracing a shadow ray, say) hides the lookup's cache miss.
    #[inline]
    pub fn prefetch(&self, parent: NodeId, key: EventKey) {
        let tag = u64::from(parent.0) << 32 | u64::from(key.0);
        let i = (spread(tag) >> self.shift) as usize & (self.slots.len() - 1);
        #[cfg(target_arch = "x86_64")]
        // SAFETY: a prefetch only hints the cache; it never faults nor reads into the
        // program, and the address is that of a live slot of this table anyway.
        #[allow(unsafe_code)]
        unsafe {
            use std::arch::x86_64::{_MM_HINT_T0, _mm_prefetch};
            _mm_prefetch::<_MM_HINT_T0>((&raw const self.slots[i]).cast::<i8>());
        }
        #[cfg(not(target_arch = "x86_64"))]
        let _ = i;
    }

    /// Makes the node (`parent`, `key`), found missing at free slot `at`.
    #[cold]
    #[inline(never)]
    fn make(&mut self, mut at: usize, tag: u64, parent: NodeId, key: EventKey) -> NodeId {
        self.builder.check_key(key);
        if self.chunk.is_full() {
            let next = self.builder.new_chunk();
            self.full.push(std::mem::replace(&mut self.chunk, next));
        }
        let id = self.chunk.next_id();
        self.chunk.nodes.push((parent.0, key.0));
        self.made += 1;
        // Every node made has one slot: `made` is the table's fill.
        if 2 * self.made > self.slots.len() as u64 {
            self.grow();
            at = self.free_slot(tag);
        }
        self.slots[at] = Slot { tag, child: id };
        NodeId(id)
    }

    fn free_slot(&self, tag: u64) -> usize {
        let mask = self.slots.len() - 1;
        let mut i = (spread(tag) >> self.shift) as usize & mask;
        while self.slots[i].tag != Self::EMPTY {
            i = (i + 1) & mask;
        }
        i
    }

    fn grow(&mut self) {
        let old = std::mem::take(&mut self.slots);
        self.slots = vec![
            Slot {
                tag: Self::EMPTY,
                child: 0
            };
            old.len() * 2
        ];
        self.shift -= 1;
        for s in old.into_iter().filter(|s| s.tag != Self::EMPTY) {
            let i = self.free_slot(s.tag);
            self.slots[i] = s;
        }
    }

    /// Nodes this handle made.
    pub fn made(&self) -> u64 {
        self.made
    }
}

impl Drop for LocalTrie<'_> {
    fn drop(&mut self) {
        let chunk = std::mem::replace(
            &mut self.chunk,
            Chunk {
                index: 0,
                nodes: Vec::new(),
            },
        );
        let mut returned = lock(&self.builder.returned);
        returned.extend(self.full.drain(..));
        returned.push(chunk);
        self.builder.made.fetch_add(self.made, Ordering::Relaxed);
    }
}

/// A finished trie, numbered in depth-first preorder.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct PathTrie {
    /// `parents[0] == u32::MAX` (the root); otherwise `parents[i] < i`.
    parents: Vec<u32>,
    /// `events[0]` is a placeholder for the root.
    events: Vec<Event>,
    /// The nodes that end a path (L, O, B), in id order: evaluators count matched paths
    /// per pass, and this list is a fraction of the events' bytes.
    terminals: Vec<u32>,
}

impl PathTrie {
    fn from_columns(parents: Vec<u32>, events: Vec<Event>) -> PathTrie {
        let terminals = (1..events.len())
            .filter(|&i| events[i].ty.is_terminator())
            .map(|i| i as u32)
            .collect();
        PathTrie {
            parents,
            events,
            terminals,
        }
    }

    pub fn len(&self) -> usize {
        self.parents.len()
    }

    pub fn is_empty(&self) -> bool {
        self.parents.len() <= 1
    }

    pub fn parent(&self, n: NodeId) -> Option<NodeId> {
        match self.parents.get(n.index()) {
            Some(&p) if p != u32::MAX => Some(NodeId(p)),
            _ => None,
        }
    }

    /// The event of node `n` (`None` for the root).
    pub fn event(&self, n: NodeId) -> Option<&Event> {
        if n.0 == 0 {
            None
        } else {
            self.events.get(n.index())
        }
    }

    pub fn parents(&self) -> &[u32] {
        &self.parents
    }

    /// The events of all nodes (index 0 is the root's placeholder).
    pub fn events(&self) -> &[Event] {
        &self.events
    }

    /// The whole event string of node `n`, camera first.
    pub fn event_string(&self, n: NodeId) -> EventString {
        let mut out = Vec::new();
        let mut cur = n;
        while let Some(e) = self.event(cur) {
            out.push(*e);
            match self.parent(cur) {
                Some(p) => cur = p,
                None => break,
            }
        }
        out.reverse();
        EventString(out)
    }

    /// For every node, one past the last id of its subtree.
    pub fn subtree_ends(&self) -> Vec<u32> {
        let n = self.len();
        let mut end: Vec<u32> = (1..=n as u32).collect();
        for i in (1..n).rev() {
            let p = self.parents[i] as usize;
            end[p] = end[p].max(end[i]);
        }
        end
    }

    /// Whether node `n` ends a complete path (its event is `L`, `O` or `B`).
    pub fn is_terminal(&self, n: NodeId) -> bool {
        self.event(n).is_some_and(|e| e.ty.is_terminator())
    }

    /// Each node's shape ([`SHAPE_ROOT`], [`SHAPE_PREFIX`], [`SHAPE_COMPLETE`] or
    /// [`SHAPE_BAD`]: not a prefix of a complete path, as are its descendants), and the first
    /// bad node in id order with why. A complete path is `C`, scattering events, then one
    /// terminator; entries belong on complete paths only.
    pub fn shapes(&self) -> (Vec<u8>, Option<(u32, &'static str)>) {
        let mut shape = vec![SHAPE_ROOT; self.len()];
        let mut first = None;
        for i in 1..shape.len() {
            let parent = shape[self.parents[i] as usize];
            shape[i] = match shape_step(parent, self.events[i].ty) {
                Ok(s) => s,
                Err(why) => {
                    if parent != SHAPE_BAD {
                        first.get_or_insert((i as u32, why));
                    }
                    SHAPE_BAD
                }
            };
        }
        (shape, first)
    }

    /// Number of nodes that end a path.
    pub fn terminal_count(&self) -> usize {
        self.terminals.len()
    }

    /// The nodes that end a path, in increasing id order.
    pub fn terminals(&self) -> &[u32] {
        &self.terminals
    }

    /// Column encoding (little-endian): parents `u32 × n`, kinds `u8 × n`
    /// (`type << 3 | scattering`, 0xFF for the root), then object, material, lobe and light
    /// slots `u32 × n` each (`id + 1`, 0 = none).
    pub fn encode(&self) -> Vec<u8> {
        let events = &self.events;
        encode_columns(&self.parents, |i| {
            if i == 0 {
                ROOT_COLUMNS
            } else {
                event_columns(&events[i])
            }
        })
    }

    /// Decodes and validates the column encoding: preorder structure (every node's parent is
    /// on the path from the root to the node before it), valid events, label ids inside the
    /// alphabet's tables. `offset` is the section's file offset, for errors (which name the
    /// first bad node, as a node-by-node decoding would).
    pub fn decode(b: &[u8], alphabet: &Alphabet, offset: u64) -> Result<PathTrie, LogError> {
        if !b.len().is_multiple_of(21) || b.is_empty() {
            return Self::decode_sequential(b, alphabet, offset);
        }
        let n = b.len() / 21;
        let u32s = |start: usize, i: usize| {
            u32::from_le_bytes(b[start + 4 * i..start + 4 * i + 4].try_into().expect("4"))
        };
        let (kinds, objs, mats, lobes, lights) = (4 * n, 5 * n, 9 * n, 13 * n, 17 * n);
        // The structure, in one sequential pass over the parents (cheap); the events, the
        // bulk of the work, in parallel. Any failure: the sequential decoding names it.
        let parents: Vec<u32> = (0..n).map(|i| u32s(0, i)).collect();
        let mut ok = parents[0] == u32::MAX && b[kinds] == 0xFF;
        let mut path: Vec<u32> = vec![0];
        for (i, &p) in parents.iter().enumerate().skip(1) {
            while path.last().is_some_and(|&top| top != p) {
                path.pop();
            }
            if path.is_empty() {
                ok = false;
                break;
            }
            path.push(i as u32);
        }
        let label = |start: usize, i: usize, len: usize| -> Result<Option<u32>, ()> {
            match u32s(start, i) {
                0 => Ok(None),
                v if (v as usize) <= len => Ok(Some(v - 1)),
                _ => Err(()),
            }
        };
        let event = |i: usize| -> Result<Event, ()> {
            if i == 0 {
                return Ok(Event::camera());
            }
            let kind = b[kinds + i];
            let ty = *EventType::ALL.get(usize::from(kind >> 3)).ok_or(())?;
            let scatter = *Scatter::ALL.get(usize::from(kind & 7)).ok_or(())?;
            if !is_valid_kind(ty, scatter) {
                return Err(());
            }
            let e = Event {
                ty,
                scatter,
                object: label(objs, i, alphabet.objects.len())?.map(ObjectId),
                material: label(mats, i, alphabet.materials.len())?.map(MaterialId),
                lobe: label(lobes, i, alphabet.materials.len())?.map(MaterialId),
                light: label(lights, i, alphabet.lights.len())?.map(LightId),
            };
            e.validate().map_err(|_| ())?;
            Ok(e)
        };
        let events: Result<Vec<Event>, ()> = if ok {
            (0..n)
                .into_par_iter()
                .with_min_len(4096)
                .map(event)
                .collect()
        } else {
            Err(())
        };
        match events {
            Ok(events) => Ok(PathTrie::from_columns(parents, events)),
            Err(()) => Self::decode_sequential(b, alphabet, offset),
        }
    }

    /// [`PathTrie::decode`] node by node: the reference, and what names the first bad node
    /// when the parallel decoding finds one.
    fn decode_sequential(b: &[u8], alphabet: &Alphabet, offset: u64) -> Result<PathTrie, LogError> {
        if !b.len().is_multiple_of(21) || b.is_empty() {
            return Err(LogError::inconsistent(
                format!("trie section of {} bytes is not 21 bytes per node", b.len()),
                offset,
            ));
        }
        let n = b.len() / 21;
        let u32s = |start: usize, i: usize| {
            u32::from_le_bytes(b[start + 4 * i..start + 4 * i + 4].try_into().expect("4"))
        };
        let kinds = 4 * n;
        let objs = 5 * n;
        let mats = 9 * n;
        let lobes = 13 * n;
        let lights = 17 * n;
        let mut parents = Vec::with_capacity(n);
        let mut events = Vec::with_capacity(n);
        let mut path: Vec<u32> = Vec::new(); // root-to-previous-node chain
        let bad =
            |i: usize, m: String| LogError::inconsistent(format!("trie node {i}: {m}"), offset);
        for i in 0..n {
            let p = u32s(0, i);
            let kind = b[kinds + i];
            if i == 0 {
                if p != u32::MAX || kind != 0xFF {
                    return Err(bad(0, "the root must have no parent and kind 0xFF".into()));
                }
                parents.push(p);
                events.push(Event::camera());
                path.push(0);
                continue;
            }
            while path.last().is_some_and(|&top| top != p) {
                path.pop();
            }
            if path.is_empty() {
                return Err(LogError::new(
                    LogErrorKind::Inconsistent(format!(
                        "trie node {i}: parent {p} is not an ancestor of the previous node \
                         (not depth-first preorder)"
                    )),
                    offset,
                ));
            }
            path.push(i as u32);
            let ty = EventType::ALL
                .get(usize::from(kind >> 3))
                .copied()
                .ok_or_else(|| bad(i, format!("unknown event kind {kind:#x}")))?;
            let scatter = Scatter::ALL
                .get(usize::from(kind & 7))
                .copied()
                .ok_or_else(|| bad(i, format!("unknown event kind {kind:#x}")))?;
            if !is_valid_kind(ty, scatter) {
                return Err(bad(i, format!("invalid event kind {kind:#x}")));
            }
            let label = |start: usize, len: usize, what: &str| -> Result<Option<u32>, LogError> {
                match u32s(start, i) {
                    0 => Ok(None),
                    v if (v as usize) <= len => Ok(Some(v - 1)),
                    v => Err(bad(
                        i,
                        format!("{what} id {} outside the table of {len}", v - 1),
                    )),
                }
            };
            let e = Event {
                ty,
                scatter,
                object: label(objs, alphabet.objects.len(), "object label")?.map(ObjectId),
                material: label(mats, alphabet.materials.len(), "material label")?.map(MaterialId),
                lobe: label(lobes, alphabet.materials.len(), "lobe label")?.map(MaterialId),
                light: label(lights, alphabet.lights.len(), "light")?.map(LightId),
            };
            e.validate().map_err(|m| bad(i, m))?;
            parents.push(p);
            events.push(e);
        }
        Ok(PathTrie::from_columns(parents, events))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn paths(a: &mut Alphabet) -> Vec<EventString> {
        [
            "C<RD'floor'><L'key'>",
            "C<RD'floor'><RG'wall'>B",
            "C<L'key'>",
            "C<RD'floor'><L'fill'>",
            "CB",
            "C<TS'glass''mglass'><TS'glass''mglass'><L'key'>",
        ]
        .iter()
        .map(|p| EventString::parse(p, a).unwrap())
        .collect()
    }

    /// The finished trie of `ps` built through the shared map, one thread.
    fn shared_trie(ps: &[EventString]) -> PathTrie {
        let t = TrieBuilder::new();
        for p in ps {
            t.path(p.events());
        }
        t.finish().0
    }

    #[test]
    fn preorder_is_independent_of_insertion_order() {
        let mut a = Alphabet::new();
        let ps = paths(&mut a);
        let build = |order: &[usize]| {
            let t = TrieBuilder::new();
            let ids: Vec<NodeId> = order.iter().map(|&i| t.path(ps[i].events())).collect();
            let (trie, perm) = t.finish();
            let finals: Vec<(usize, u32)> = order
                .iter()
                .zip(ids)
                .map(|(&i, id)| (i, perm[id.index()]))
                .collect();
            (trie, finals)
        };
        let (t1, f1) = build(&[0, 1, 2, 3, 4, 5]);
        let (t2, f2) = build(&[5, 3, 1, 4, 0, 2]);
        assert_eq!(t1, t2);
        for (i, id) in f1 {
            assert_eq!(f2.iter().find(|x| x.0 == i).unwrap().1, id);
            assert_eq!(t1.event_string(NodeId(id)), ps[i]);
        }
        // Preorder: parents before children, subtrees contiguous.
        let ends = t1.subtree_ends();
        for i in 1..t1.len() {
            let p = t1.parents()[i] as usize;
            assert!(p < i);
            assert!(ends[i] <= ends[p]);
        }
        assert_eq!(ends[0] as usize, t1.len());
        assert_eq!(t1.terminal_count(), 6);
    }

    #[test]
    fn encode_decode_round_trip_and_validation() {
        let mut a = Alphabet::new();
        let ps = paths(&mut a);
        let t = TrieBuilder::new();
        for p in &ps {
            t.path(p.events());
        }
        let (trie, _) = t.finish();
        let bytes = trie.encode();
        assert_eq!(PathTrie::decode(&bytes, &a, 0).unwrap(), trie);
        // A label id outside the tables.
        let mut small = a.clone();
        small.lights = Default::default();
        assert!(PathTrie::decode(&bytes, &small, 0).is_err());
        // Not preorder: point node 2's parent at a later node.
        let mut broken = bytes.clone();
        broken[8..12].copy_from_slice(&5u32.to_le_bytes());
        assert!(PathTrie::decode(&broken, &a, 0).is_err());
        assert!(PathTrie::decode(&bytes[..bytes.len() - 1], &a, 0).is_err());
    }

    /// The parallel decoding gives the sequential one's result on intact and damaged bytes:
    /// the same trie, or an error naming the same first bad node.
    #[test]
    fn parallel_decoding_equals_sequential() {
        let mut a = Alphabet::new();
        let ps = paths(&mut a);
        let t = TrieBuilder::new();
        let diffuse = Event::new(EventType::Reflect, Scatter::Diffuse);
        let glossy = Event::new(EventType::Reflect, Scatter::Glossy);
        for p in &ps {
            // Many more nodes than one parallel chunk: chains of diffuse and glossy
            // bounces (r's bits) under each path's first event, ending as the path does.
            for r in 1..1500u32 {
                let mut node = t.path(&p.events()[..1]);
                for bit in 0..=r.ilog2() {
                    node = t.child(node, if r >> bit & 1 == 1 { glossy } else { diffuse });
                }
                let _ = t.child(node, p.events()[p.events().len() - 1]);
            }
            t.path(p.events());
        }
        let (trie, _) = t.finish();
        assert!(trie.len() > 5000, "{}", trie.len());
        let bytes = trie.encode();
        let same = |b: &[u8]| match (
            PathTrie::decode(b, &a, 7),
            PathTrie::decode_sequential(b, &a, 7),
        ) {
            (Ok(x), Ok(y)) => x == y,
            (Err(x), Err(y)) => x.to_string() == y.to_string(),
            _ => false,
        };
        assert!(same(&bytes));
        let mut x = 0x9E37_79B9_7F4A_7C15u64;
        for _ in 0..400 {
            x = x
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            let mut b = bytes.clone();
            let at = (x >> 11) as usize % b.len();
            b[at] ^= 1 << ((x >> 3) % 8);
            // A second flip later in the file: the first bad node must still be named.
            let at2 = (at + 1 + (x >> 40) as usize % 1000).min(b.len() - 1);
            b[at2] ^= 0x80;
            assert!(same(&b), "flips at {at} and {at2}");
        }
    }

    #[test]
    fn cached_lookups_give_the_same_ids() {
        let mut a = Alphabet::new();
        let ps = paths(&mut a);
        let t = TrieBuilder::new();
        let mut cache = TrieCache::new(3);
        for p in ps.iter().chain(&ps) {
            let plain = t.path(p.events());
            let cached = p
                .events()
                .iter()
                .fold(NodeId::ROOT, |n, e| t.child_cached(&mut cache, n, *e));
            assert_eq!(plain, cached);
        }
        assert!(cache.map.len() <= 3);
    }

    #[test]
    fn interned_keys_give_the_same_nodes_as_events() {
        let mut a = Alphabet::new();
        let ps = paths(&mut a);
        let t = TrieBuilder::new();
        let by_event: Vec<NodeId> = ps.iter().map(|p| t.path(p.events())).collect();
        for (p, &want) in ps.iter().zip(&by_event) {
            let keys: Vec<EventKey> = p.events().iter().map(|e| t.intern(*e)).collect();
            // Interning is stable: an equal event gets the same key again.
            assert_eq!(
                keys,
                p.events().iter().map(|e| t.intern(*e)).collect::<Vec<_>>()
            );
            let got = keys.iter().fold(NodeId::ROOT, |n, &k| t.child_key(n, k));
            assert_eq!(got, want);
        }
        // Distinct events, distinct keys.
        let camera = t.intern(Event::camera());
        assert_ne!(camera, t.intern(Event::background()));
        let n = t.len();
        let (trie, perm) = t.finish();
        assert_eq!(trie.len(), n);
        for (p, id) in ps.iter().zip(by_event) {
            assert_eq!(trie.event_string(NodeId(perm[id.index()])), *p);
        }
    }

    #[test]
    fn builder_ids_are_unique_and_known_to_the_snapshot() {
        let mut a = Alphabet::new();
        let ps = paths(&mut a);
        let t = TrieBuilder::new();
        let before = t.ids();
        let mut seen = std::collections::HashSet::new();
        for p in &ps {
            let mut n = NodeId::ROOT;
            for e in &p.0 {
                let c = t.child(n, *e);
                assert!(t.ids().contains(c.0), "a fresh id is in a new snapshot");
                seen.insert((n, *e, c));
                n = c;
            }
        }
        let ids = t.ids();
        let distinct: std::collections::HashSet<NodeId> = seen.iter().map(|x| x.2).collect();
        // One id per (parent, event), all different, all known; the earlier snapshot knows
        // only the root.
        assert_eq!(distinct.len(), seen.len());
        assert_eq!(t.len(), distinct.len() + 1);
        assert!(
            distinct
                .iter()
                .all(|c| ids.contains(c.0) && c.0 < ids.bound())
        );
        assert!(before.contains(0) && distinct.iter().all(|c| !before.contains(c.0)));
    }

    /// Many distinct paths: more nodes than one id chunk and than a fresh handle's table.
    fn many_paths(a: &mut Alphabet, n: usize) -> Vec<EventString> {
        (0..n)
            .map(|i| {
                let s = format!("C<RD'o{}'><RG'o{}'><L'l{}'>", i % 97, (i / 97) % 89, i % 3);
                EventString::parse(&s, a).unwrap()
            })
            .collect()
    }

    #[test]
    fn local_handles_give_the_shared_trie() {
        let mut a = Alphabet::new();
        let mut ps = paths(&mut a);
        ps.extend(many_paths(&mut a, 6000));
        let want = shared_trie(&ps);
        // One node per distinct path (no duplicates in the shared map).
        let n_shared = want.len();
        // Four handles on four threads, each making an overlapping part of the paths (twice,
        // so every lookup after the first finds its node), and the shared map making some.
        let t = TrieBuilder::new();
        let made: Vec<Vec<(usize, NodeId)>> = std::thread::scope(|s| {
            let handles: Vec<_> = (0..4)
                .map(|k| {
                    let (t, ps) = (&t, &ps);
                    s.spawn(move || {
                        let mut local = t.local();
                        let mut out = Vec::new();
                        for round in 0..2 {
                            for (i, p) in ps.iter().enumerate().skip(k).step_by(2) {
                                let node = p
                                    .events()
                                    .iter()
                                    .fold(NodeId::ROOT, |n, e| local.child(n, *e));
                                if round == 0 {
                                    out.push((i, node));
                                } else {
                                    let first = out.iter().find(|x| x.0 == i).unwrap().1;
                                    assert_eq!(node, first, "a handle gives one id per path");
                                }
                            }
                        }
                        out
                    })
                })
                .collect();
            handles.into_iter().map(|h| h.join().unwrap()).collect()
        });
        let by_shared: Vec<(usize, NodeId)> = (0..ps.len())
            .step_by(5)
            .map(|i| (i, t.path(ps[i].events())))
            .collect();
        // Every handle made every prefix of its paths: more nodes than the distinct ones.
        assert!(t.len() > n_shared);
        let f = t.finish_checked();
        assert_eq!(f.unreachable, 0);
        // The compact form encodes to the same bytes and names the same paths.
        assert_eq!(f.encode(), want.encode());
        assert_eq!(emitted(&f), f.encode());
        for (i, node) in made.iter().flatten().chain(&by_shared) {
            let id = NodeId(f.perm[node.index()]);
            assert_eq!(f.event_string(id), ps[*i], "path {i}");
        }
        assert_eq!(f.len(), want.len());
        assert_eq!(f.terminals, want.terminal_count());
        assert_eq!(f.into_trie(), want);
    }

    /// The pieces of [`FinishedTrie::emit_encoded`], joined.
    fn emitted(f: &FinishedTrie) -> Vec<u8> {
        let mut out = Vec::new();
        f.emit_encoded(|b| {
            assert!(
                !b.is_empty() && b.len() <= 1 << 16,
                "a piece of {} bytes",
                b.len()
            );
            out.extend_from_slice(b);
            Ok::<(), ()>(())
        })
        .unwrap();
        out
    }

    #[test]
    fn emitted_pieces_are_the_encoding_of_a_large_trie() {
        // 1 + 1 + 300 + 300 × 300 nodes: every column spans several pieces.
        let mut a = Alphabet::new();
        let labels: Vec<String> = (0..300).map(|i| format!("o{i}")).collect();
        let events: Vec<Event> = labels
            .iter()
            .map(|l| {
                EventString::parse(&format!("C<RD'{l}'>B"), &mut a)
                    .unwrap()
                    .events()[1]
            })
            .collect();
        let t = TrieBuilder::new();
        let mut local = t.local();
        let c = local.child(NodeId::ROOT, Event::camera());
        for &e1 in &events {
            let n1 = local.child(c, e1);
            for &e2 in &events {
                local.child(n1, e2);
            }
        }
        drop(local);
        let f = t.finish_checked();
        assert_eq!(f.len(), 2 + 300 + 300 * 300);
        assert_eq!(emitted(&f), f.encode());
        // A failing sink stops the emission at once.
        let mut calls = 0;
        assert_eq!(
            f.emit_encoded(|_| {
                calls += 1;
                Err("full")
            }),
            Err("full")
        );
        assert_eq!(calls, 1);
    }

    #[test]
    fn get_and_prefetch_make_nothing() {
        let mut a = Alphabet::new();
        let ps = paths(&mut a);
        let t = TrieBuilder::new();
        let mut local = t.local();
        let keys: Vec<EventKey> = ps[0].events().iter().map(|e| local.intern(*e)).collect();
        // Nothing known yet: `get` finds nothing and neither call makes a node.
        local.prefetch(NodeId::ROOT, keys[0]);
        assert_eq!(local.get(NodeId::ROOT, keys[0]), None);
        assert_eq!(local.made(), 0);
        let mut n = NodeId::ROOT;
        for &k in &keys {
            let c = local.child_key(n, k);
            local.prefetch(n, k);
            assert_eq!(local.get(n, k), Some(c));
            n = c;
        }
        assert_eq!(local.made(), keys.len() as u64);
        assert_eq!(local.get(n, keys[0]), None);
        assert_eq!(local.made(), keys.len() as u64);
    }

    #[test]
    fn a_handle_s_orphan_is_unreachable() {
        let mut a = Alphabet::new();
        let ps = paths(&mut a);
        let t = TrieBuilder::new();
        {
            let mut local = t.local();
            for p in &ps {
                p.events()
                    .iter()
                    .fold(NodeId::ROOT, |n, e| local.child(n, *e));
            }
            // A parent inside the handle's chunk that was never made, and one beyond all.
            let gap = NodeId(t.ids().bound() - 1);
            local.child(gap, Event::background());
            local.child(NodeId(u32::MAX - 1), Event::background());
        }
        let f = t.finish_checked();
        assert_eq!(f.unreachable, 2);
        assert_eq!(f.into_trie(), shared_trie(&ps));
    }

    #[test]
    #[should_panic(expected = "was not made by this trie builder")]
    fn a_foreign_event_key_is_refused() {
        let t = TrieBuilder::new();
        t.child_key(NodeId::ROOT, EventKey(7));
    }

    #[test]
    fn concurrent_insertion_gives_one_node_per_path() {
        let mut a = Alphabet::new();
        let ps = paths(&mut a);
        let t = TrieBuilder::new();
        std::thread::scope(|s| {
            for k in 0..4 {
                let (t, ps) = (&t, &ps);
                s.spawn(move || {
                    for r in 0..200 {
                        t.path(ps[(k + r) % ps.len()].events());
                    }
                });
            }
        });
        let (trie, _) = t.finish();
        assert_eq!(trie, shared_trie(&ps));
    }
}
