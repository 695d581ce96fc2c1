//! The policy network on real observations: shapes, masks, and gradients reaching every
//! trainable part (the graph encoders included).

use crate::support;

use essg_net::{self as net, NetConfig, ObsTensors, PolicyNet};
use essg_sim::actions::{ActionSpace, StageMask};
use essg_sim::cache::Cache;
use essg_sim::env::{EnvConfig, World};
use essg_sim::obs;
use essg_sim::plan::{EgoEnv, EgoWorld};
use std::sync::OnceLock;
use tch::{nn, nn::OptimizerConfig, Device, Kind, Tensor};

fn cache() -> &'static Cache {
    static C: OnceLock<(tempfile::TempDir, Cache)> = OnceLock::new();
    &C.get_or_init(|| {
        let dir = tempfile::tempdir().unwrap();
        let mut p = support::tiny_params();
        p.image_size = 32;
        let (_, c) = support::build(dir.path(), "net.lmdb", &[support::kitchen(1)], &p);
        (dir, c)
    })
    .1
}

fn steps(space: ActionSpace, n: usize, t: usize) -> Vec<net::StepObs> {
    let world = EgoWorld::new(World::new(cache(), EnvConfig { action_space: space, ..EnvConfig::default() }).unwrap()).unwrap();
    let mut b = EgoEnv::batch(&world, vec![0], n, 5);
    let motions = space.motions(4);
    let mut out = Vec::new();
    for k in 0..t {
        out.extend(b.envs.iter().map(obs::observe));
        let acts: Vec<_> = (0..n).map(|i| motions[(i * 31 + k * 7) % motions.len()]).collect();
        b.step(&acts).unwrap();
    }
    out
}

/// The batch with each distinct pose's images and each distinct graph once encodes every
/// row, and gives the weights the gradients, as the batch with every row's own copy.
#[test]
fn distinct_poses_and_graphs_encode_and_learn_as_every_row_s_own() {
    use essg_net::graph::{GraphBatch, GraphRef, GraphTensors};
    tch::set_num_threads(1);
    tch::manual_seed(3);
    let vs = nn::VarStore::new(Device::Cpu);
    let cfg = NetConfig::small();
    let netw = PolicyNet::new(&vs.root(), &cfg, ActionSpace::Mh, 0);
    // Every step twice, the second time after all others: repeated poses and graphs.
    let st = steps(ActionSpace::Mh, 4, 3);
    let refs: Vec<&net::StepObs> = st.iter().chain(st.iter()).collect();
    let o = ObsTensors::build(&refs, cache(), obs::visual_needs(&cfg, cache()), Device::Cpu).unwrap();
    let rows = o.image_rows.as_ref().expect("repeated poses are batched once");
    assert!(o.depth.as_ref().unwrap().size()[0] <= 12 && o.gssg.num_graphs <= 12);
    let graphs = |f: fn(&net::StepObs) -> &obs::GraphObs| {
        let g: Vec<GraphRef> = refs.iter().map(|st| GraphRef { nodes: &f(st).nodes, edges: &f(st).edges }).collect();
        GraphTensors::new(&GraphBatch::build(&g), Device::Cpu)
    };
    let own = ObsTensors {
        n: o.n,
        image_rows: None,
        rgb_features: None,
        rgb_images: o.rgb_images.as_ref().map(|x| x.index_select(0, rows)),
        depth: o.depth.as_ref().map(|x| x.index_select(0, rows)),
        prev_action: o.prev_action.shallow_clone(),
        stagnation: o.stagnation.shallow_clone(),
        lssg: graphs(|st| &st.lssg),
        gssg: graphs(|st| &st.gssg),
        ego: None,
    };
    let w = Tensor::randn([24, cfg.state_dim() - cfg.stagnation_dim], (Kind::Float, Device::Cpu));
    let vars = vs.trainable_variables();
    let run = |o: &ObsTensors| {
        let enc = netw.encode(o).unwrap();
        let loss = (&enc.partial * &w).sum(Kind::Float) + enc.depth_feat.as_ref().unwrap().sum(Kind::Float);
        (enc.partial.detach(), Tensor::run_backward(&[loss], &vars, false, false))
    };
    let ((y, g), (y_own, g_own)) = (run(&o), run(&own));
    let diff = |a: &Tensor, b: &Tensor| f64::try_from((a - b).abs().max()).unwrap();
    assert_eq!(y.size(), [24, cfg.state_dim() - cfg.stagnation_dim]);
    assert!(diff(&y, &y_own) < 1e-5 * (1.0 + f64::try_from(y_own.abs().max()).unwrap()));
    let mut compared = 0;
    for (a, b) in g.iter().zip(&g_own) {
        if a.defined() && b.defined() {
            assert!(diff(a, b) < 1e-4 * (1.0 + f64::try_from(b.abs().max()).unwrap()));
            compared += 1;
        }
    }
    assert!(compared > 20, "the encoders' weights are compared ({compared})");
}

#[test]
fn forward_shapes_and_masked_distributions() {
    tch::set_num_threads(1);
    tch::manual_seed(0);
    let vs = nn::VarStore::new(Device::Cpu);
    let cfg = NetConfig::small();
    let netw = PolicyNet::new(&vs.root(), &cfg, ActionSpace::Mh, 0);
    let st = steps(ActionSpace::Mh, 4, 3);
    let refs: Vec<&net::StepObs> = st.iter().collect();
    let o = ObsTensors::build(&refs, cache(), obs::visual_needs(&cfg, cache()), Device::Cpu).unwrap();
    let enc = netw.encode(&o).unwrap();
    assert_eq!(enc.partial.size(), [12, cfg.state_dim() - cfg.stagnation_dim]);
    let starts = Tensor::zeros([12], (Kind::Int64, Device::Cpu));
    let (out, state) = netw.core(&enc, &o.stagnation, &starts, 3, 4, &netw.zero_state(4));
    assert_eq!(out.logits.len(), 3);
    assert_eq!(out.logits[0].size(), [12, 24]);
    assert_eq!(out.logits[1].size(), [12, 21]);
    assert_eq!(out.logits[2].size(), [12, 2]);
    assert_eq!(out.value.size(), [12]);
    assert_eq!(out.collision.unwrap().size(), [12]);
    assert_eq!(state.0.size(), [cfg.core_layers, 4, cfg.core_hidden]);
    // Stage 1 masks: 8 rotations, 2 lengths; masked entries get probability 0 and the
    // entropy is that of the admissible set.
    let m = StageMask::new(ActionSpace::Mh, 1);
    let rmask = Tensor::from_slice(&m.rotation).view([1, 24]).expand([12, 24], false);
    let logp = net::masked_log_softmax(&out.logits[0], &rmask);
    let p: Vec<f64> = Vec::try_from(logp.exp().sum_dim_intlist([-1i64].as_slice(), false, Kind::Double)).unwrap();
    assert!(p.iter().all(|s| (s - 1.0).abs() < 1e-5));
    let masked_p: f64 = logp.exp().masked_select(&rmask.logical_not()).sum(Kind::Double).double_value(&[]);
    assert_eq!(masked_p, 0.0);
    let uniform = net::masked_entropy(
        &net::masked_log_softmax(&Tensor::zeros([1, 24], (Kind::Float, Device::Cpu)), &rmask.get(0).unsqueeze(0)),
        &rmask.get(0).unsqueeze(0),
    );
    assert!((uniform.double_value(&[0]) - (8f64).ln()).abs() < 1e-5);
}

#[test]
fn one_update_changes_every_trainable_part() {
    tch::set_num_threads(1);
    tch::manual_seed(1);
    let vs = nn::VarStore::new(Device::Cpu);
    let cfg = NetConfig::small();
    let netw = PolicyNet::new(&vs.root(), &cfg, ActionSpace::Mh, 0);
    let before: Vec<(String, Tensor)> = vs.variables().into_iter().map(|(k, v)| (k, v.detach().copy())).collect();
    let mut st = steps(ActionSpace::Mh, 3, 4);
    for (i, s) in st.iter_mut().enumerate() {
        s.stagnation = [0.1 * i as f32, 0.05, 0.5];
    }
    let refs: Vec<&net::StepObs> = st.iter().collect();
    let o = ObsTensors::build(&refs, cache(), obs::visual_needs(&cfg, cache()), Device::Cpu).unwrap();
    assert!(o.gssg.num_edges > 0 && o.lssg.num_edges > 0, "real views carry edges");
    let indeg = Tensor::zeros([o.gssg.node_type.size()[0]], (Kind::Float, Device::Cpu)).index_add(
        0,
        &o.gssg.dst,
        &Tensor::ones([o.gssg.num_edges], (Kind::Float, Device::Cpu)),
    );
    eprintln!("gssg nodes {} edges {} max in-degree {}", o.gssg.node_type.size()[0], o.gssg.num_edges, indeg.max().double_value(&[]));
    let mut opt = nn::Adam::default().build(&vs, 1e-3).unwrap();
    let enc = netw.encode(&o).unwrap();
    let starts = Tensor::zeros([12], (Kind::Int64, Device::Cpu));
    let (out, _) = netw.core(&enc, &o.stagnation, &starts, 4, 3, &netw.zero_state(3));
    let loss = out
        .logits
        .iter()
        .map(|l| l.log_softmax(-1, Kind::Float).select(1, 0).mean(Kind::Float))
        .fold(out.value.pow_tensor_scalar(2).mean(Kind::Float), |a, b| a - b)
        + out.collision.unwrap().pow_tensor_scalar(2).mean(Kind::Float);
    opt.zero_grad();
    loss.backward();
    opt.step();
    let after = vs.variables();
    let mut unchanged = Vec::new();
    for (k, v0) in &before {
        let v1 = &after[k];
        // The attention pools' score biases are added to every item of a graph before the
        // per-graph softmax, which cancels them: their gradient is zero in exact arithmetic
        // and only rounding ever moved them (this check failed in CI when it did not).
        let softmax_invariant = k.ends_with("node_score.bias") || k.ends_with("edge_score.bias");
        if v1.requires_grad() && !softmax_invariant && (v1 - v0).abs().max().double_value(&[]) == 0.0 {
            unchanged.push(k.clone());
        }
    }
    // Embedding rows of types, relations and actions absent from this batch do not move,
    // but every other weight tensor must.
    assert!(unchanged.is_empty(), "parameters without gradient: {unchanged:?}");
    assert!(before.iter().any(|(k, _)| k.starts_with("gssg.hgt0")) && before.iter().any(|(k, _)| k.starts_with("lssg.hgt1")));
}

#[test]
fn mh_stop_head_starts_at_its_prior() {
    tch::manual_seed(3);
    let vs = nn::VarStore::new(Device::Cpu);
    // The recipe's prior (the default, 1/40, is checked by the early-stop figure below).
    let cfg = NetConfig { stop_prior: essg_sim::netconfig::UNIFORM_STOP_PRIOR, ..NetConfig::small() };
    let netw = PolicyNet::new(&vs.root(), &cfg, ActionSpace::Mh, 0);
    let st = steps(ActionSpace::Mh, 4, 2);
    let refs: Vec<&net::StepObs> = st.iter().collect();
    let o = ObsTensors::build(&refs, cache(), obs::visual_needs(&cfg, cache()), Device::Cpu).unwrap();
    let enc = netw.encode(&o).unwrap();
    let starts = Tensor::zeros([8], (Kind::Int64, Device::Cpu));
    let (out, _) = netw.core(&enc, &o.stagnation, &starts, 2, 4, &netw.zero_state(4));
    let p_stop: Vec<f32> = Vec::try_from(out.logits[2].softmax(-1, Kind::Float).select(1, 1)).unwrap();
    let prior = cfg.stop_prior as f32;
    assert!(p_stop.iter().all(|&p| (p - prior).abs() < 0.5 * prior), "{p_stop:?}");
    // A fresh policy's episodes run to the 40-step budget about as often as the uniform
    // random policy's (1/505 per step): the earlier prior of 1/40 ended 64 % of them early.
    let early = |p: f32| 1.0 - (1.0 - p).powi(40);
    let worst = p_stop.iter().copied().fold(0.0f32, f32::max);
    assert!(early(worst) < 0.15 && early(essg_sim::netconfig::STOP_PRIOR as f32) > 0.6, "P(Stop before the budget) {:.3}", early(worst));
}

/// Greedy evaluation takes the most probable action; sampled evaluation draws from the
/// policy's own distribution, so a fresh policy over the MH heads differs from its argmax
/// almost everywhere, from the same start poses.
#[test]
fn sampled_acting_draws_from_the_policy_and_greedy_takes_its_argmax() {
    use essg_net::rollout::{first_episodes, Acting};
    let (_vs, netw, world, needs) = fresh_mh_policy(5, 6);
    let run = |acting: Acting| first_episodes(&world, cache(), &netw, needs, 0, 8, 4, 11, acting).unwrap();
    let greedy = run(Acting { greedy: true, ..Acting::SAMPLED });
    let warm = run(Acting::SAMPLED);
    assert_eq!(greedy.len(), 8);
    for (g, w) in greedy.iter().zip(&warm) {
        assert_eq!(g.start, w.start, "the same start poses");
    }
    let same = greedy.iter().zip(&warm).filter(|(g, w)| g.actions[0] == w.actions[0]).count();
    assert!(same < 4, "sampled, the first actions are drawn ({same} of 8 equal the argmax)");
}

/// A learned policy runs in the same evaluation loop as the reference policies: with the
/// same seed its envs start where theirs do, and each env's first episode ends there.
#[test]
fn a_learned_policy_is_evaluated_from_the_reference_policies_start_poses() {
    use essg_net::rollout::{first_episodes, Acting};
    use essg_sim::plan::policy::ReferenceBatch;
    let (_vs, netw, world, needs) = fresh_mh_policy(6, 8);
    let learned = first_episodes(&world, cache(), &netw, needs, 0, 5, 4, 21, Acting::SAMPLED).unwrap();
    let random =
        essg_sim::eval::first_episodes(&mut ReferenceBatch::new(&world, 0, 5, 4, 21, "random", Default::default()).unwrap()).unwrap();
    assert_eq!(learned.iter().map(|f| f.start).collect::<Vec<_>>(), random.iter().map(|f| f.start).collect::<Vec<_>>());
    for f in &learned {
        assert_eq!(f.actions.len() as u32, f.stats.length);
        assert!(f.stats.stopped || f.stats.length == 8, "{:?}", f.stats);
    }
}

/// `net.length_head = "per_rotation"`: the length head holds a row of lengths per rotation,
/// and the actor draws the length given the rotation it drew.
#[test]
fn a_per_rotation_length_head_draws_the_length_given_the_rotation() {
    use essg_net::rollout::{first_episodes, Acting};
    use essg_sim::netconfig::LengthHead;
    tch::manual_seed(7);
    let vs = nn::VarStore::new(Device::Cpu);
    let cfg = NetConfig { length_head: LengthHead::PerRotation, ..NetConfig::small() };
    let netw = PolicyNet::new(&vs.root(), &cfg, ActionSpace::Mh, 0);
    assert!(netw.per_rotation());
    let st = steps(ActionSpace::Mh, 2, 2);
    let refs: Vec<&net::StepObs> = st.iter().collect();
    let o = ObsTensors::build(&refs, cache(), obs::visual_needs(&cfg, cache()), Device::Cpu).unwrap();
    let out =
        netw.core(&netw.encode(&o).unwrap(), &o.stagnation, &Tensor::zeros([4], (Kind::Int64, Device::Cpu)), 2, 2, &netw.zero_state(2)).0;
    assert_eq!(out.logits[1].size(), [4, 24 * 21]);
    assert_eq!(cfg.head_widths(ActionSpace::Mh), vec![24, 24 * 21, 2]);
    // Each rotation's row all but forces one length, (rotation * 5) mod 21.
    let pick = |r: u8| (r as usize * 5) % 21;
    let vars = vs.variables();
    tch::no_grad(|| {
        let _ = vars["heads.h1.l2.weight"].shallow_clone().zero_();
        let bias: Vec<f32> = (0..24 * 21).map(|k| if k % 21 == pick((k / 21) as u8) { 0.0 } else { -40.0 }).collect();
        vars["heads.h1.l2.bias"].shallow_clone().copy_(&Tensor::from_slice(&bias));
    });
    let world =
        EgoWorld::new(World::new(cache(), EnvConfig { action_space: ActionSpace::Mh, max_steps: 6, ..EnvConfig::default() }).unwrap())
            .unwrap();
    let eps = first_episodes(&world, cache(), &netw, obs::visual_needs(&cfg, cache()), 0, 8, 4, 13, Acting::SAMPLED).unwrap();
    let moves: Vec<(u8, u8)> = eps
        .iter()
        .flat_map(|f| f.actions.iter())
        .filter_map(|a| match *a {
            essg_sim::actions::Action::Multi { rotation, length, stop: false } => Some((rotation, length)),
            _ => None,
        })
        .collect();
    assert!(moves.len() >= 20, "{} moves", moves.len());
    assert!(moves.iter().all(|&(r, l)| l as usize == pick(r)), "every length is its rotation's: {moves:?}");
    let rotations: std::collections::BTreeSet<u8> = moves.iter().map(|m| m.0).collect();
    assert!(rotations.len() >= 5, "the rotations are still drawn: {rotations:?}");
}

/// A freshly initialised `small` MH policy (torch seeded with `seed`) and an MH world of
/// `max_steps` steps over the test cache.
fn fresh_mh_policy(seed: i64, max_steps: u32) -> (nn::VarStore, PolicyNet, std::sync::Arc<EgoWorld>, essg_sim::obs::VisualNeeds) {
    tch::manual_seed(seed);
    let vs = nn::VarStore::new(Device::Cpu);
    let cfg = NetConfig::small();
    let netw = PolicyNet::new(&vs.root(), &cfg, ActionSpace::Mh, 0);
    let world = EgoWorld::new(World::new(cache(), EnvConfig { action_space: ActionSpace::Mh, max_steps, ..EnvConfig::default() }).unwrap())
        .unwrap();
    let needs = obs::visual_needs(&cfg, cache());
    (vs, netw, world, needs)
}

/// `[teacher] stop = false`: the teacher's targets for the MH Stop head are zero (so the
/// imitation leaves that head to the reward), and those of the other heads are unchanged.
#[test]
fn a_teacher_that_does_not_teach_stop_leaves_the_stop_targets_out() {
    use essg_net::rollout::Teacher;
    use essg_sim::netconfig::LengthHead;
    let world = EgoWorld::new(World::new(cache(), EnvConfig { action_space: ActionSpace::Mh, ..EnvConfig::default() }).unwrap()).unwrap();
    let b = EgoEnv::batch(&world, vec![0], 6, 11);
    let label =
        |stop: bool| Teacher::new(ActionSpace::Mh, 0.0, None, true, LengthHead::Independent).teaching_stop(stop).label(&b.envs, &[], 4);
    let ((acts, full), (acts_no, no_stop)) = (label(true), label(false));
    assert_eq!(acts, acts_no, "the teacher's actions do not change");
    let width = full.len() / acts.len();
    assert_eq!(width, 24 + 21 + 2);
    for (a, z) in full.chunks(width).zip(no_stop.chunks(width)) {
        assert!((a[width - 2] + a[width - 1] - 1.0).abs() < 1e-6, "the Stop head's target is a distribution: {:?}", &a[width - 2..]);
        assert_eq!(&z[width - 2..], &[0.0, 0.0]);
        assert_eq!(&a[..width - 2], &z[..width - 2]);
    }
}

/// `[teacher] stop_below`: the explorer teacher labels Stop, a one-hot on the Stop head,
/// where its best motion scores below the threshold (every state, with one above any score),
/// and without one it labels no Stop at all.
#[test]
fn the_explorer_teacher_labels_stop_below_its_threshold() {
    use essg_net::rollout::Teacher;
    use essg_sim::netconfig::LengthHead;
    use essg_sim::plan::policy::EXPLORER_FRONTIER;
    let world = EgoWorld::new(World::new(cache(), EnvConfig { action_space: ActionSpace::Mh, ..EnvConfig::default() }).unwrap()).unwrap();
    let b = EgoEnv::batch(&world, vec![0], 6, 11);
    let label = |t: Option<f32>| {
        Teacher::new(ActionSpace::Mh, 0.0, Some(EXPLORER_FRONTIER), true, LengthHead::Independent)
            .stopping(essg_sim::plan::policy::StopRule::below(t))
            .label(&b.envs, &[], 4)
    };
    let (walks, _) = label(None);
    assert!(walks.iter().all(|&a| a != ActionSpace::Mh.stop()), "without a threshold the explorer walks on");
    let (stops, targets) = label(Some(1e9));
    assert!(stops.iter().all(|&a| a == ActionSpace::Mh.stop()), "{stops:?}");
    let width = targets.len() / stops.len();
    for row in targets.chunks(width) {
        assert_eq!(&row[width - 2..], &[0.0, 1.0], "the Stop head's target is Stop");
    }
    // `[teacher] stop_at`: Stop as step 3, so from the third state on (two steps taken).
    let mut b = EgoEnv::batch(&world, vec![0], 6, 11);
    let mut clock = Teacher::new(ActionSpace::Mh, 0.0, Some(EXPLORER_FRONTIER), true, LengthHead::Independent)
        .stopping(essg_sim::plan::policy::StopRule { at: Some(3), ..Default::default() });
    for step in 0..3 {
        let (acts, targets) = clock.label(&b.envs, &[], 4);
        let want = if step == 2 { [0.0, 1.0] } else { [1.0, 0.0] };
        for (a, row) in acts.iter().zip(targets.chunks(width)) {
            assert_eq!(*a == ActionSpace::Mh.stop(), step == 2, "step {step}: {a:?}");
            assert_eq!(&row[width - 2..], &want, "step {step}: the Stop head's target");
        }
        if step < 2 {
            for (e, &a) in b.envs.iter_mut().zip(&acts) {
                e.step(a).unwrap();
            }
        }
    }
}

/// The explorer teacher reads the frontier's worth of each motion's end view from what the
/// per-motion inputs of the same states counted (`obs::observe_with_worth`): its actions and
/// targets are those it gives when it counts the views itself, state by state along random
/// walks, and another state's worth would change them (it is read, not ignored).
#[test]
fn the_explorer_teacher_given_the_inputs_worth_labels_as_it_does_alone() {
    use essg_net::rollout::Teacher;
    use essg_sim::actions::Action;
    use essg_sim::netconfig::LengthHead;
    use essg_sim::plan::ego::EgoConfig;
    use essg_sim::plan::policy::EXPLORER_FRONTIER;
    let ego = EgoConfig { enabled: true, motions: true, walk: true, ..EgoConfig::default() };
    let world =
        EgoWorld::new(World::new(cache(), EnvConfig { action_space: ActionSpace::Mh, ego, ..EnvConfig::default() }).unwrap()).unwrap();
    let mut b = EgoEnv::batch(&world, vec![0], 6, 23);
    let teacher = || Teacher::new(ActionSpace::Mh, 0.0, Some(EXPLORER_FRONTIER), false, LengthHead::PerRotation);
    let (mut alone, mut given, mut swapped) = (teacher(), teacher(), teacher());
    let mut differ = 0;
    for step in 0..12u8 {
        let worth: Vec<Vec<f32>> = b.envs.iter().map(|e| obs::observe_with_worth(e).1).collect();
        assert!(worth.iter().all(|w| w.len() == essg_sim::plan::affordance::MOTIONS));
        let mut rotated = worth.clone();
        rotated.rotate_left(1);
        let (a, ta) = alone.label(&b.envs, &[], 4);
        let (g, tg) = given.label(&b.envs, &worth, 4);
        let (s, _) = swapped.label(&b.envs, &rotated, 4);
        assert_eq!((a.clone(), ta), (g, tg), "step {step}: the same labels");
        differ += a.iter().zip(&s).filter(|(x, y)| x != y).count();
        for e in b.envs.iter_mut() {
            let info = e.step(Action::Multi { rotation: (step * 5) % 24, length: 4 + step % 5, stop: false }).unwrap();
            if info.done {
                e.reset();
            }
        }
    }
    assert!(differ > 0, "another env's worth changes the labels");
}

/// `[stop] rule = "explorer"`: an explorer follows each of a learned policy's evaluation
/// episodes, its memory fed by the policy's own views, and where its Stop rule stops the
/// policy's action is Stop. The walk before is the policy's own, and the rule stops at the
/// first state where the signals that `stopping::replay_signals` reads off the same walk
/// say it should: the online rule is the one the offline analysis scores.
#[test]
fn the_explorer_s_stop_rule_ends_a_learned_policy_s_episodes_where_its_signals_say() {
    use essg_net::rollout::{first_episodes, Acting, RuleStop};
    use essg_sim::plan::policy::StopRule;
    let (_vs, netw, world, needs) = fresh_mh_policy(7, 30);
    let rule = |rule: StopRule| Some(RuleStop { rule, frontier: essg_sim::plan::policy::EXPLORER_FRONTIER, lookahead: true });
    let run =
        |stop: Option<RuleStop>| first_episodes(&world, cache(), &netw, needs, 0, 8, 4, 13, Acting { stop, ..Acting::SAMPLED }).unwrap();
    let free = run(None);
    // The same walk up to the Stop: the explorer changes no sampling.
    let same_walk = |ruled: &[essg_sim::eval::FirstEpisode], want: &dyn Fn(usize) -> usize| {
        for (k, (f, r)) in free.iter().zip(ruled).enumerate() {
            let n = want(k);
            assert_eq!(f.start, r.start);
            assert_eq!(r.actions.len(), n, "episode {k}: {} steps, the rule's are {n} (free: {})", r.actions.len(), f.actions.len());
            assert!(r.stats.stopped, "episode {k} ends by Stop");
            assert_eq!(r.actions[..n - 1], f.actions[..n - 1], "episode {k}: the policy's own walk before the Stop");
        }
    };
    // The clock: Stop as step 4, or sooner where the policy's own head stopped.
    same_walk(&run(rule(StopRule { at: Some(4), ..Default::default() })), &|k| free[k].actions.len().min(4));
    // A score threshold: the first state whose best two-step score is below it.
    let signals = essg_sim::plan::stopping::replay_signals(&world, 4, &free, essg_sim::plan::policy::EXPLORER_FRONTIER, true).unwrap();
    let mut best: Vec<f32> = signals.iter().flat_map(|s| s.iter().skip(1).map(|x| x.explorer.best)).collect();
    best.sort_by(f32::total_cmp);
    let below = best[best.len() / 3];
    assert!(below > 0.0, "the walks' scores: {best:?}");
    let first = |k: usize| {
        signals[k].iter().position(|x| x.explorer.best < below).map_or(free[k].actions.len(), |t| (t + 1).min(free[k].actions.len()))
    };
    assert!((0..free.len()).any(|k| first(k) < free[k].actions.len()), "the threshold stops some walk early");
    same_walk(&run(rule(StopRule::below(Some(below)))), &first);
}
