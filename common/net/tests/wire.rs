//! Wire messages: round trips, the learner's rebuilt observations bit for bit (compact and
//! full encodings), bytes per transition, validation of bad contents, and a property test
//! that arbitrary, truncated and corrupted bytes are refused without a panic.

use crate::support;

use essg_net::rollout::{Actor, Block, ChunkHeader};
use essg_net::{params, visual_needs, NetConfig, ObsTensors, PolicyNet, StepObs};
use essg_proto::wire::{self, Chunk, ChunkLimits, Encoding, MsgKind, Weights, WireError};
use essg_sim::actions::{Action, ActionSpace};
use essg_sim::cache::Cache;
use essg_sim::env::{EnvConfig, World};
use essg_sim::plan::EgoWorld;
use proptest::prelude::*;
use std::sync::OnceLock;
use tch::{nn, Device, Tensor};

struct Fixture {
    _dir: tempfile::TempDir,
    cache: Cache,
    net_vs: nn::VarStore,
    net: PolicyNet,
    block: Block,
}

// SAFETY of Sync: the fixture is only read, and tch tensors are thread-safe for reads.
struct Shared(Fixture);
unsafe impl Sync for Shared {}
unsafe impl Send for Shared {}

fn fx() -> &'static Fixture {
    static F: OnceLock<Shared> = OnceLock::new();
    &F.get_or_init(|| {
        tch::set_num_threads(1);
        tch::manual_seed(3);
        let dir = tempfile::tempdir().unwrap();
        let mut p = support::tiny_params();
        p.image_size = 32;
        let (_, cache) = support::build(dir.path(), "wire.lmdb", &support::procedural(2, 11), &p);
        let world =
            EgoWorld::new(World::new(&cache, EnvConfig { action_space: ActionSpace::Sh16, ..EnvConfig::default() }).unwrap()).unwrap();
        let cfg = NetConfig::small();
        let vs = nn::VarStore::new(Device::Cpu);
        let net = PolicyNet::new(&vs.root(), &cfg, ActionSpace::Sh16, 0);
        let mut actor = Actor::new(&world, vec![0, 1], 3, 5, &net, visual_needs(&cfg, &cache));
        let block = actor.collect(&net, &cache, 45, 4).unwrap();
        Shared(Fixture { _dir: dir, cache, net_vs: vs, net, block })
    })
    .0
}

fn header(seq: u64) -> ChunkHeader<'static> {
    static A1: std::sync::LazyLock<essg_proto::keys::ActorId> = std::sync::LazyLock::new(|| "a1".parse().unwrap());
    ChunkHeader { run: "r1", actor: &A1, seq, learner_instance: 9, policy_version: 4 }
}

fn chunk(enc: Encoding) -> Chunk {
    let f = fx();
    f.block.to_chunk(&header(0), enc, &f.cache, visual_needs(&f.net.cfg, &f.cache), 100.0).unwrap()
}

fn limits<'a>(poses: &'a [usize]) -> ChunkLimits<'a> {
    let c = &fx().net.cfg;
    ChunkLimits {
        run: "r1",
        t: 45,
        space: ActionSpace::Sh16,
        state_layers: c.core_layers as u32,
        state_hidden: c.core_hidden as u32,
        poses,
        max_envs: 64,
    }
}

fn poses() -> Vec<usize> {
    fx().cache.scenes.iter().map(|s| s.num_poses()).collect()
}

fn obs_tensors(blk: &Block, cache: &Cache) -> ObsTensors {
    let refs: Vec<&StepObs> = blk.obs.iter().collect();
    ObsTensors::build(&refs, blk.visual_source(cache), visual_needs(&fx().net.cfg, cache), Device::Cpu).unwrap()
}

fn same(a: &Tensor, b: &Tensor) -> bool {
    a.size() == b.size() && a.kind() == b.kind() && a.equal(b)
}

fn assert_same_obs(a: &ObsTensors, b: &ObsTensors) {
    let opt = |x: &Option<Tensor>, y: &Option<Tensor>| match (x, y) {
        (Some(x), Some(y)) => same(x, y),
        (None, None) => true,
        _ => false,
    };
    assert!(opt(&a.rgb_images, &b.rgb_images), "RGB differs");
    assert!(opt(&a.depth, &b.depth), "depth differs");
    assert!(opt(&a.rgb_features, &b.rgb_features), "features differ");
    assert!(same(&a.prev_action, &b.prev_action) && same(&a.stagnation, &b.stagnation), "action or stagnation inputs differ");
    for (x, y) in [(&a.lssg, &b.lssg), (&a.gssg, &b.gssg)] {
        assert!(
            same(&x.node_type, &y.node_type)
                && same(&x.node_feat, &y.node_feat)
                && same(&x.node_graph, &y.node_graph)
                && same(&x.src, &y.src)
                && same(&x.dst, &y.dst)
                && same(&x.rel, &y.rel)
                && same(&x.edge_graph, &y.edge_graph)
                && x.rel_offsets == y.rel_offsets,
            "graph batch differs"
        );
    }
}

#[test]
fn chunks_round_trip_and_the_learner_rebuilds_the_actors_observations_bit_for_bit() {
    let f = fx();
    let actor_view = obs_tensors(&f.block, &f.cache);
    assert!(actor_view.rgb_images.is_some() && actor_view.depth.is_some(), "the fixture exercises both image kinds");
    let mut sizes = Vec::new();
    for enc in [Encoding::Compact, Encoding::Full] {
        let c = chunk(enc);
        let bytes = wire::encode(MsgKind::Chunk, &c, true);
        sizes.push(bytes.len() as f64 / c.transitions() as f64);
        let back: Chunk = wire::decode(MsgKind::Chunk, &bytes, 1 << 30).unwrap();
        assert_eq!(back, c);
        back.validate(&limits(&poses())).unwrap();
        let blk = Block::from_chunks(&[back], 32, Device::Cpu).unwrap();
        assert_eq!(blk.images.is_some(), enc == Encoding::Full);
        // Full: read from the chunk's pixels alone, with no cache behind them.
        assert_same_obs(&actor_view, &obs_tensors(&blk, &f.cache));
        assert!(same(&blk.h0.0, &f.block.h0.0) && same(&blk.h0.1, &f.block.h0.1));
        assert_eq!(
            (blk.actions.clone(), blk.logp.clone(), blk.rewards.clone(), blk.dones.clone(), blk.starts.clone()),
            (f.block.actions.clone(), f.block.logp.clone(), f.block.rewards.clone(), f.block.dones.clone(), f.block.starts.clone())
        );
        assert_eq!(blk.bootstrap, f.block.bootstrap);
        assert_eq!(blk.episodes.len(), f.block.episodes.len());
    }
    eprintln!("bytes per transition: compact {:.0}, full {:.0} (32 px)", sizes[0], sizes[1]);
    assert!(sizes[1] > 2.0 * sizes[0], "the full encoding carries the images: {sizes:?}");
}

#[test]
fn chunks_of_two_actors_sit_side_by_side_in_one_block() {
    let f = fx();
    let a = chunk(Encoding::Compact);
    let mut b = a.clone();
    b.actor = "a2".parse().unwrap();
    b.rewards.iter_mut().for_each(|r| *r += 1.0);
    let blk = Block::from_chunks(&[a.clone(), b.clone()], 32, Device::Cpu).unwrap();
    let n = a.b as usize;
    assert_eq!((blk.b, blk.t), (2 * n, a.t as usize));
    for s in 0..blk.t {
        for e in 0..n {
            assert_eq!(blk.rewards[s * 2 * n + e], a.rewards[s * n + e]);
            assert_eq!(blk.rewards[s * 2 * n + n + e], b.rewards[s * n + e]);
        }
    }
    assert_eq!(blk.h0.0.size()[1], 2 * n as i64);
    assert_eq!(blk.episodes.len(), 2 * f.block.episodes.len());
    assert!(blk.episodes.iter().skip(f.block.episodes.len()).all(|(e, _)| *e >= n));
}

#[test]
fn weights_round_trip_into_another_network() {
    let f = fx();
    let w = Weights { run: "r1".into(), learner_instance: 1, version: 3, stage: 4, synchronous: true, tensors: params::export(&f.net_vs) };
    let bytes = wire::encode(MsgKind::Weights, &w, false);
    let back: Weights = wire::decode(MsgKind::Weights, &bytes, 1 << 30).unwrap();
    back.validate("r1").unwrap();
    assert!(matches!(back.validate("other"), Err(WireError::ForeignRun { .. })));
    tch::manual_seed(99);
    let vs2 = nn::VarStore::new(Device::Cpu);
    let _net2 = PolicyNet::new(&vs2.root(), &f.net.cfg, ActionSpace::Sh16, 0);
    params::import(&vs2, &back.tensors).unwrap();
    for (name, t) in f.net_vs.variables() {
        assert!(same(&t, &vs2.variables()[&name]), "{name} differs after import");
    }
    // A network of another shape refuses them with the tensor's name.
    let vs3 = nn::VarStore::new(Device::Cpu);
    let _net3 = PolicyNet::new(&vs3.root(), &f.net.cfg, ActionSpace::Mh, 0);
    let e = params::import(&vs3, &back.tensors).unwrap_err();
    assert!(matches!(e, essg_net::NetError::Weights(_)), "{e:?}");
    let e = e.to_string();
    assert!(e.contains("tensor") || e.contains("tensors"), "{e}");
}

#[test]
fn chunks_with_bad_contents_are_refused_with_the_reason() {
    let p = poses();
    let lim = limits(&p);
    let good = chunk(Encoding::Compact);
    good.validate(&lim).unwrap();
    type Mutation = Box<dyn Fn(&mut Chunk)>;
    let cases: Vec<(&str, Mutation)> = vec![
        ("foreign_run", Box::new(|c| c.run = "other".into())),
        ("invalid", Box::new(|c| c.t = 11)),
        ("invalid", Box::new(|c| c.actions[3] = Action::Single(16))),
        ("invalid", Box::new(|c| c.actions[0] = Action::Multi { rotation: 0, length: 0, stop: false })),
        ("invalid", Box::new(|c| c.obs[2].pose = 1_000_000)),
        ("invalid", Box::new(|c| c.obs[2].scene = 7)),
        ("invalid", Box::new(|c| c.rewards[1] = f32::NAN)),
        (
            "invalid",
            Box::new(|c| {
                c.logp.pop();
            }),
        ),
        ("invalid", Box::new(|c| c.state_shape[2] += 1)),
        (
            "invalid",
            Box::new(|c| {
                c.h0.pop();
            }),
        ),
        ("invalid", Box::new(|c| c.flags[0] = 0x80)),
        ("invalid", Box::new(|c| c.stage = 0)),
        (
            "invalid",
            Box::new(|c| {
                let e = c.episodes.first().expect("the fixture finishes episodes").1.clone();
                c.episodes.push((99, e));
            }),
        ),
        ("invalid", Box::new(|c| c.obs[0].gssg.edges.push((0, 200, 1)))),
        ("invalid", Box::new(|c| c.obs[0].lssg.nodes.push((9999, [0.0; 4])))),
        ("invalid", Box::new(|c| c.encoding = Encoding::Full)),
    ];
    for (i, (reason, f)) in cases.iter().enumerate() {
        let mut c = good.clone();
        f(&mut c);
        let e = c.validate(&lim).expect_err(&format!("case {i} must be refused"));
        assert_eq!(e.reason(), *reason, "case {i}: {e}");
    }
}

#[test]
fn envelopes_name_what_is_wrong() {
    let c = chunk(Encoding::Compact);
    let bytes = wire::encode(MsgKind::Chunk, &c, true);
    let d = |b: &[u8]| wire::decode::<Chunk>(MsgKind::Chunk, b, 1 << 30).unwrap_err();
    assert!(matches!(d(&bytes[..10]), WireError::Truncated { .. }));
    assert!(matches!(d(&bytes[..bytes.len() - 1]), WireError::Truncated { .. }));
    let mut v = bytes.clone();
    v[4] = 9;
    assert!(matches!(d(&v), WireError::Version { found: 9, .. }));
    let mut v = bytes.clone();
    v[0] = b'X';
    assert_eq!(d(&v), WireError::BadMagic);
    let mut v = bytes.clone();
    let last = v.len() - 1;
    v[last] ^= 1;
    assert_eq!(d(&v), WireError::Checksum);
    assert!(matches!(wire::decode::<Chunk>(MsgKind::Weights, &bytes, 1 << 30), Err(WireError::Kind { .. })));
    assert!(matches!(wire::decode::<Chunk>(MsgKind::Chunk, &bytes, 100), Err(WireError::Oversized { .. })));
    // A sound envelope around a body of another shape.
    let other = wire::encode(MsgKind::Chunk, &vec![1u32, 2, 3], true);
    assert!(matches!(d(&other), WireError::Malformed(_)));
}

fn encoded() -> &'static Vec<u8> {
    static B: OnceLock<Vec<u8>> = OnceLock::new();
    B.get_or_init(|| wire::encode(MsgKind::Chunk, &chunk(Encoding::Compact), true))
}

fn refused(bytes: &[u8]) -> bool {
    match wire::decode::<Chunk>(MsgKind::Chunk, bytes, 64 << 20) {
        Err(_) => true,
        Ok(c) => c.validate(&limits(&poses())).is_err(),
    }
}

proptest! {
    // 100,000 arbitrary inputs, then 100,000 truncated or corrupted copies of a real chunk.
    #![proptest_config(ProptestConfig { cases: 100_000, failure_persistence: None, ..ProptestConfig::default() })]

    #[test]
    fn arbitrary_bytes_are_refused(mut bytes in proptest::collection::vec(any::<u8>(), 0..512), header in any::<bool>()) {
        if header && bytes.len() >= 8 {
            // A plausible header in front, so the later checks are reached too.
            bytes[..4].copy_from_slice(b"ESSG");
            bytes[4..6].copy_from_slice(&wire::PROTOCOL_VERSION.to_le_bytes());
            bytes[6] = MsgKind::Chunk as u8;
            bytes[7] &= 1;
        }
        prop_assert!(refused(&bytes));
    }

    #[test]
    fn truncated_or_corrupted_chunks_are_refused(cut in any::<prop::sample::Index>(), flips in proptest::collection::vec((any::<prop::sample::Index>(), 1u8..=255), 0..4), truncate in any::<bool>()) {
        let mut v = encoded().clone();
        if truncate || flips.is_empty() {
            v.truncate(cut.index(v.len()));
        }
        for (i, x) in &flips {
            let k = i.index(v.len().max(1));
            if let Some(b) = v.get_mut(k) {
                *b ^= x;
            }
        }
        // Two flips of one byte can cancel out: only changed messages count.
        prop_assume!(v != *encoded());
        prop_assert!(refused(&v));
    }
}
