//! The policy network: encoders (RGB, depth, previous action, stagnation signal, LSSG and
//! GSSG graph encoders) concatenated into the state vector, a 2-layer LSTM core, the action
//! heads (SH: one categorical; MH: rotation, length and Stop), the value head and the
//! collision head on the depth features (bypassing the core).
//!
//! Options beyond the paper (its configs leave them off): the egocentric inputs' embedding,
//! a feed-forward core (`net.core = "mlp"`), an MH length head per rotation
//! (`net.length_head = "per_rotation"`: `p(rotation) p(length | rotation)`), a score of each
//! motion from its own inputs (`net.motion_inputs`, its weights optionally started at the
//! explorer's, `net.motion_prior`), and a state vector without the RGB embedding or the graph
//! encoders (`net.use_rgb`, `net.use_graphs`).
//!
//! Parameters live under stable names (`rgb`, `depth`, `lssg`, `gssg`, `core`, `heads`, ...)
//! so actor and learner load the same checkpoints.

use crate::error::NetError;
use crate::graph::GraphEncoder;
use crate::obs::ObsTensors;
use essg_sim::actions::{ActionSpace, MH_LENGTHS, MH_ROTATIONS};
use essg_sim::netconfig::{CoreKind, LengthHead, NetConfig};
use essg_sim::plan::affordance::{explorer_weights, MOTIONS};
use tch::{nn, nn::Module, Device, Kind, Tensor};

enum RgbEncoder {
    /// Trainable head on cached frozen-backbone features.
    Features(nn::Linear),
    /// Small CNN trained end to end on the cached RGB images.
    Cnn(Vec<nn::Conv2D>, nn::Linear),
}

/// A stack of strided convolutions named `conv0`, `conv1`, ... under `p`.
pub fn conv_stack(p: &nn::Path, input: i64, convs: &[[i64; 3]]) -> Vec<nn::Conv2D> {
    let mut c_in = input;
    convs
        .iter()
        .enumerate()
        .map(|(i, &[c, k, s])| {
            let conv = nn::conv2d(p / format!("conv{i}"), c_in, c, k, nn::ConvConfig { stride: s, ..Default::default() });
            c_in = c;
            conv
        })
        .collect()
}

/// ReLU convolutions, then global average pooling: `[n, channels]`.
pub fn run_convs(convs: &[nn::Conv2D], x: &Tensor) -> Tensor {
    run_convs_columns(convs, x, 1)
}

/// ReLU convolutions, then average pooling to `columns` column bands (1: global):
/// `[n, channels * columns]`.
pub fn run_convs_columns(convs: &[nn::Conv2D], x: &Tensor, columns: i64) -> Tensor {
    let mut y = x.shallow_clone();
    for c in convs {
        y = c.forward(&y).relu();
    }
    if columns <= 1 {
        y.mean_dim([2i64, 3].as_slice(), false, Kind::Float)
    } else {
        y.adaptive_avg_pool2d([1, columns]).flatten(1, -1)
    }
}

struct Mlp2(nn::Linear, nn::Linear);

impl Mlp2 {
    fn new(p: &nn::Path, i: i64, h: i64, o: i64) -> Self {
        Mlp2(nn::linear(p / "l1", i, h, Default::default()), nn::linear(p / "l2", h, o, Default::default()))
    }
    fn forward(&self, x: &Tensor) -> Tensor {
        self.1.forward(&self.0.forward(x).relu())
    }
}

/// Encoded inputs of a batch of steps.
pub struct Encoded {
    /// State vector without the stagnation embedding: `[M, state_dim - stagnation_dim]`.
    pub partial: Tensor,
    pub depth_feat: Option<Tensor>,
    /// The stagnation signal's input: the GSSG embedding `[M, graph_dim]` (the paper's), or
    /// the egocentric embedding `[M, ego_dim]` without `net.use_graphs`.
    pub gssg: Tensor,
    /// The per-motion inputs `[M, 504, k]` (`net.motion_inputs`; k = 4, 5 with the walk, 6 with the look-ahead too).
    pub motions: Option<Tensor>,
}

/// The score of each MH motion from its own inputs (`net.motion_inputs`): a small MLP of
/// the inputs plus a state-dependent weighting of them, and the Stop head's term from the
/// best value of each input over the motions (what is left to gain anywhere). With
/// `net.motion_prior` the weighting's bias starts at that multiple of the one-step
/// explorer's weights, so a fresh policy already draws the explorer's kind of motion.
struct MotionScorer {
    mlp: Mlp2,
    weights: nn::Linear,
    stop: nn::Linear,
}

/// States per piece of the motion scorer's MLP: its hidden layer is `[rows, 504, 32]`. A
/// minibatch's in one piece (640 states, 41 MB) lay above glibc's largest mmap threshold
/// (32 MB), so that every such tensor and its gradient were mapped and unmapped afresh, page
/// by page, in every forward and backward pass; pieces of 256 states (16.5 MB) came from the
/// heap but still streamed through memory op by op. Pieces of 16 states (1 MB) stay in the
/// cache from the forward op to the next and through each piece's backward: the forward and
/// backward of a 640-state minibatch take 72 ms against 125 ms with 256 states (1 thread;
/// 59 against 109 ms with 2; `cargo bench -p essg-net --bench scorer_pieces`). The same
/// products, row by row.
pub const SCORER_ROWS: i64 = 16;

/// Hidden units per motion of the motion scorer's MLP.
pub const SCORER_HIDDEN: i64 = 32;

/// `piece` applied to `f` in pieces of `rows` rows along its first dimension, the outputs
/// concatenated (one call when `f` has no more rows): how the motion scorer runs its MLP,
/// and what `benches/scorer_pieces.rs` times.
pub fn in_pieces(f: &Tensor, rows: i64, piece: impl Fn(&Tensor) -> Tensor) -> Tensor {
    if f.size()[0] <= rows {
        return piece(f);
    }
    let parts: Vec<Tensor> = f.split(rows, 0).iter().map(piece).collect();
    Tensor::cat(&parts, 0)
}

impl MotionScorer {
    /// The MLP's score of every motion, `[M, 504]`, in pieces of [`SCORER_ROWS`] states.
    fn mlp_scores(&self, f: &Tensor) -> Tensor {
        in_pieces(f, SCORER_ROWS, |c| self.mlp.forward(c).squeeze_dim(-1))
    }
}

/// The core: the paper's LSTM, or feed-forward ReLU layers.
enum Core {
    Lstm(Vec<LstmLayer>),
    Mlp(Vec<nn::Linear>),
}

/// One layer of the LSTM core: the parameters `nn::lstm` makes (`weight_ih_l{k}`,
/// `weight_hh_l{k}`, `bias_ih_l{k}`, `bias_hh_l{k}` under `core`), PyTorch's gate order
/// (input, forget, cell, output).
pub struct LstmLayer {
    w_ih: Tensor,
    w_hh: Tensor,
    b_ih: Tensor,
    b_hh: Tensor,
}

impl LstmLayer {
    /// The layers of `nn::lstm(p, in_dim, hidden, layers)`, created under `p` with its
    /// names and initialisation.
    pub fn stack(p: &nn::Path, in_dim: i64, hidden: i64, layers: i64) -> Vec<LstmLayer> {
        let _ = nn::lstm(p, in_dim, hidden, nn::RNNConfig { num_layers: layers, batch_first: true, ..Default::default() });
        let get = |name: String| p.get(&name).expect("nn::lstm made its parameters");
        (0..layers)
            .map(|k| LstmLayer {
                w_ih: get(format!("weight_ih_l{k}")),
                w_hh: get(format!("weight_hh_l{k}")),
                b_ih: get(format!("bias_ih_l{k}")),
                b_hh: get(format!("bias_hh_l{k}")),
            })
            .collect()
    }
}

/// Runs the stacked LSTM `layers` over `t` steps of `b` sequences (`x`: `[t * b, in]`,
/// time-major: row `k * b + e` is step `k` of sequence `e`) from `state` (`(h, c)`, each
/// `[layers, b, hidden]`), multiplying each layer's state by `keep` (`[t, b, 1]`: 0 zeroes
/// a sequence's state before that step, a new episode) before every step. Returns the last
/// layer's outputs `[t * b, hidden]` and the final state.
///
/// The same function as a one-step `nn::LSTM` call per step, computed layer by layer: each
/// layer's input projection of all `t` steps is one matrix product (as PyTorch's own
/// multi-step LSTM does), so that its weights and their gradient are read and written once
/// per pass, not once per step (for the `paper` preset's 1,024-unit core these are 47 MB).
pub fn lstm_replay(
    layers: &[LstmLayer],
    x: &Tensor,
    keep: &Tensor,
    t: i64,
    b: i64,
    state: &(Tensor, Tensor),
) -> (Tensor, (Tensor, Tensor)) {
    let mut input = x.shallow_clone();
    let (mut last_h, mut last_c) = (Vec::new(), Vec::new());
    for (k, l) in layers.iter().enumerate() {
        let proj = input.linear(&l.w_ih, Some(&(&l.b_ih + &l.b_hh))).view([t, b, -1]);
        let w_hh = l.w_hh.tr();
        let (mut h, mut c) = (state.0.get(k as i64), state.1.get(k as i64));
        let mut outs = Vec::with_capacity(t as usize);
        for s in 0..t {
            let m = keep.get(s);
            h = &h * &m;
            c = &c * &m;
            let gates = proj.get(s).addmm(&h, &w_hh).chunk(4, 1);
            c = gates[1].sigmoid() * &c + gates[0].sigmoid() * gates[2].tanh();
            h = gates[3].sigmoid() * c.tanh();
            outs.push(h.shallow_clone());
        }
        input = Tensor::cat(&outs, 0);
        last_h.push(h);
        last_c.push(c);
    }
    (input, (Tensor::stack(&last_h, 0), Tensor::stack(&last_c, 0)))
}

/// Outputs of the heads for a batch of steps.
pub struct Outputs {
    /// Raw logits per head (`[M, n]`, `n` from `NetConfig::head_widths`), masks not applied.
    pub logits: Vec<Tensor>,
    pub value: Tensor,
    pub collision: Option<Tensor>,
    /// The MH length head holds one row of lengths per rotation (`net.length_head =
    /// "per_rotation"`): `logits[1]` is `[M, 24 * 21]`, rotation-major.
    pub per_rotation: bool,
}

impl Outputs {
    /// The logits of head `h` over its classes (`[M, classes]`): a `per_rotation` length
    /// head's row of the given `rotation` of each step (`[M]` indices); every other head's
    /// own logits.
    pub fn head_logits(&self, h: usize, rotation: &Tensor) -> Tensor {
        let l = &self.logits[h];
        if h != 1 || !self.per_rotation {
            return l.shallow_clone();
        }
        let (m, n) = (l.size()[0], MH_LENGTHS as i64);
        let rows = rotation.to_kind(Kind::Int64).view([m, 1, 1]).expand([m, 1, n], false);
        l.view([m, MH_ROTATIONS as i64, n]).gather(1, &rows, false).squeeze_dim(1)
    }

    /// A `per_rotation` length head's log-probabilities over the admissible lengths (`mask`,
    /// `[1, 21]`) for every rotation: `[M, 24, 21]`, inadmissible lengths 0.
    pub fn length_log_probs_per_rotation(&self, mask: &Tensor) -> Tensor {
        let l = &self.logits[1];
        let (m, n) = (l.size()[0], MH_LENGTHS as i64);
        let l = l.view([m, MH_ROTATIONS as i64, n]);
        let keep = mask.view([1, 1, n]).expand_as(&l);
        masked_log_softmax(&l, &keep).masked_fill(&keep.logical_not(), 0.0)
    }
}

pub struct PolicyNet {
    pub cfg: NetConfig,
    pub space: ActionSpace,
    pub device: Device,
    rgb: Option<RgbEncoder>,
    depth: Option<(Vec<nn::Conv2D>, nn::Linear)>,
    collision: Option<Mlp2>,
    act_emb: Vec<nn::Embedding>,
    ego: Option<nn::Linear>,
    motion: Option<MotionScorer>,
    stag: Mlp2,
    graphs: Option<(GraphEncoder, GraphEncoder)>,
    core: Core,
    post: nn::Linear,
    post_norm: nn::LayerNorm,
    heads: Vec<Mlp2>,
    value: Mlp2,
}

impl PolicyNet {
    /// Builds the network under `p`. `rgb_features` is the dimension of cached backbone
    /// features (0: the small RGB CNN on images).
    pub fn new(p: &nn::Path, cfg: &NetConfig, space: ActionSpace, rgb_features: i64) -> PolicyNet {
        crate::memory::keep_freed_tensors();
        let c = cfg;
        let rgb = c.use_rgb.then(|| {
            if rgb_features > 0 {
                RgbEncoder::Features(nn::linear(p / "rgb" / "head", rgb_features, c.rgb_dim, Default::default()))
            } else {
                let last = c.rgb_convs.last().map_or(3, |l| l[0]);
                RgbEncoder::Cnn(
                    conv_stack(&(p / "rgb"), 3, &c.rgb_convs),
                    nn::linear(p / "rgb" / "out", last, c.rgb_dim, Default::default()),
                )
            }
        });
        let depth = c.use_depth.then(|| {
            let last = c.depth_convs.last().map_or(1, |l| l[0]);
            (
                conv_stack(&(p / "depth"), 1, &c.depth_convs),
                nn::linear(p / "depth" / "out", last * c.depth_columns.max(1), c.depth_dim, Default::default()),
            )
        });
        let collision = c.use_depth.then(|| Mlp2::new(&(p / "collision"), c.depth_dim, c.collision_hidden, 1));
        let act_emb = match space {
            ActionSpace::Mh => vec![
                nn::embedding(p / "action" / "rotation", MH_ROTATIONS as i64 + 1, c.action_dim, Default::default()),
                nn::embedding(p / "action" / "length", MH_LENGTHS as i64 + 1, c.action_dim, Default::default()),
            ],
            _ => vec![nn::embedding(p / "action" / "single", space.head_sizes()[0] as i64 + 1, c.action_dim, Default::default())],
        };
        let heads: Vec<Mlp2> = c
            .head_widths(space)
            .iter()
            .enumerate()
            .map(|(i, &n)| Mlp2::new(&(p / "heads" / format!("h{i}")), c.core_hidden, c.head_hidden, n as i64))
            .collect();
        if space == ActionSpace::Mh {
            // Stop head prior: logits (0, ln(p / (1 - p))) with a near-zero output layer.
            let out = &heads[2].1;
            tch::no_grad(|| {
                let mut w = out.ws.shallow_clone();
                let _ = w.f_mul_scalar_(0.01).expect("scale");
                if let Some(b) = &out.bs {
                    let prior = Tensor::from_slice(&[0.0f32, (c.stop_prior / (1.0 - c.stop_prior)).ln() as f32]).to_device(p.device());
                    let mut b = b.shallow_clone();
                    b.copy_(&prior);
                }
            });
        }
        let core = match c.core {
            CoreKind::Lstm => Core::Lstm(LstmLayer::stack(&(p / "core"), c.state_dim(), c.core_hidden, c.core_layers)),
            CoreKind::Mlp => Core::Mlp(
                (0..c.core_layers)
                    .map(|i| {
                        nn::linear(
                            p / "core" / format!("l{i}"),
                            if i == 0 { c.state_dim() } else { c.core_hidden },
                            c.core_hidden,
                            Default::default(),
                        )
                    })
                    .collect(),
            ),
        };
        PolicyNet {
            cfg: c.clone(),
            space,
            device: p.device(),
            rgb,
            depth,
            collision,
            act_emb,
            ego: (c.ego_inputs > 0).then(|| nn::linear(p / "ego", c.ego_inputs - c.motion_inputs, c.ego_dim, Default::default())),
            motion: (c.motion_inputs > 0).then(|| {
                let q = p / "motion";
                let per = c.motion_inputs / MOTIONS as i64;
                let stop = nn::linear(&q / "stop", per, 2, Default::default());
                // Near zero at first: the Stop prior holds.
                tch::no_grad(|| {
                    let _ = stop.ws.shallow_clone().f_mul_scalar_(0.01).expect("scale");
                    if let Some(b) = &stop.bs {
                        let _ = b.shallow_clone().zero_();
                    }
                });
                let weights = nn::linear(&q / "weights", c.core_hidden, per, Default::default());
                if c.motion_prior > 0.0 {
                    // The weights' bias starts at the explorer's weighting of the raw inputs.
                    let w: Vec<f32> = explorer_weights(per as usize).iter().map(|&x| x * c.motion_prior as f32).collect();
                    tch::no_grad(|| {
                        if let Some(b) = &weights.bs {
                            let _ = b.shallow_clone().zero_();
                            b.narrow(0, 0, per).copy_(&Tensor::from_slice(&w).to_device(b.device()));
                        }
                    });
                }
                MotionScorer { mlp: Mlp2::new(&(&q / "mlp"), per, SCORER_HIDDEN, 1), weights, stop }
            }),
            stag: Mlp2::new(&(p / "stagnation"), 3, c.stagnation_hidden, c.stagnation_dim),
            graphs: c.use_graphs.then(|| (GraphEncoder::new(&(p / "lssg"), c), GraphEncoder::new(&(p / "gssg"), c))),
            core,
            post: nn::linear(p / "post", c.core_hidden, c.core_hidden, Default::default()),
            post_norm: nn::layer_norm(p / "post_norm", vec![c.core_hidden], Default::default()),
            heads,
            value: Mlp2::new(&(p / "value"), c.core_hidden, c.head_hidden, 1),
        }
    }

    /// Whether the MH length head is drawn given the rotation (`net.length_head`).
    pub fn per_rotation(&self) -> bool {
        self.space == ActionSpace::Mh && self.cfg.length_head == LengthHead::PerRotation
    }

    /// Zero recurrent state for `b` envs: `(h, c)`, each `[layers, b, core_hidden]`.
    pub fn zero_state(&self, b: i64) -> (Tensor, Tensor) {
        let z = Tensor::zeros([self.cfg.core_layers, b, self.cfg.core_hidden], (Kind::Float, self.device));
        (z.shallow_clone(), z)
    }

    /// Encodes every input except the stagnation signal.
    pub fn encode(&self, o: &ObsTensors) -> Result<Encoded, NetError> {
        let bad = |m: &str| Err(NetError::Inputs(m.to_string()));
        // The visual inputs are per distinct pose: encoded once, then read per row.
        let per_row = |x: Tensor| crate::obs::per_row(x, o.image_rows.as_ref());
        let rgb = match (&self.rgb, &o.rgb_features, &o.rgb_images) {
            (None, ..) => None,
            (Some(RgbEncoder::Features(l)), Some(f), _) => Some(per_row(l.forward(f).relu())),
            (Some(RgbEncoder::Cnn(convs, out)), _, Some(img)) => Some(per_row(out.forward(&run_convs(convs, img)).relu())),
            (Some(RgbEncoder::Features(_)), ..) => return bad("the network reads cached backbone features; the cache has none"),
            (Some(RgbEncoder::Cnn(..)), ..) => return bad("the network reads RGB images; the cache stores none"),
        };
        let depth_feat = match (&self.depth, &o.depth) {
            (Some((convs, out)), Some(d)) => {
                Some(per_row(out.forward(&run_convs_columns(convs, &(d.clamp(0.0, 10.0) / 10.0), self.cfg.depth_columns)).relu()))
            }
            (Some(_), None) => return bad("the network reads depth images; the cache stores none"),
            (None, _) => None,
        };
        let act = match self.space {
            ActionSpace::Mh => self.act_emb[0].forward(&o.prev_action.select(1, 0)) + self.act_emb[1].forward(&o.prev_action.select(1, 1)),
            _ => self.act_emb[0].forward(&o.prev_action.select(1, 0)),
        };
        let mut motions = None;
        let ego = match (&self.ego, &o.ego) {
            (Some(l), Some(e)) if e.size()[1] == self.cfg.ego_inputs => {
                let (m, k) = (self.cfg.motion_inputs, self.cfg.ego_inputs - self.cfg.motion_inputs);
                if m > 0 {
                    // One contiguous copy: the scorer's pieces and its amax read the block
                    // again and again, and as a strided view of the egocentric rows every
                    // piece's linear copied its rows first (the MLP's forward of a 640-state
                    // minibatch 45-65 ms in the update, 20 ms from the copy).
                    motions = Some(e.narrow(1, k, m).contiguous().view([e.size()[0], MOTIONS as i64, m / MOTIONS as i64]));
                }
                Some(l.forward(&e.narrow(1, 0, k)).relu())
            }
            (Some(_), Some(e)) => {
                return Err(NetError::Inputs(format!(
                    "the network reads {} egocentric inputs, the observations carry {}",
                    self.cfg.ego_inputs,
                    e.size()[1]
                )))
            }
            (Some(_), None) => return bad("the network reads egocentric inputs ([env.ego]); the observations carry none"),
            (None, Some(_)) => return bad("the observations carry egocentric inputs the network does not read"),
            (None, None) => None,
        };
        let mut parts: Vec<Tensor> = rgb.into_iter().collect();
        if let Some(d) = &depth_feat {
            parts.push(d.shallow_clone());
        }
        parts.push(act);
        let summary = match (&self.graphs, &ego) {
            (Some((l, g)), _) => {
                let gssg = g.forward(&o.gssg);
                parts.extend([l.forward(&o.lssg), gssg.shallow_clone()]);
                gssg
            }
            (None, Some(e)) => e.shallow_clone(),
            (None, None) => return bad("a network without graph encoders needs the egocentric inputs"),
        };
        parts.extend(ego);
        Ok(Encoded { partial: Tensor::cat(&parts, 1), depth_feat, gssg: summary, motions })
    }

    /// Runs the core over `t` steps of `b` envs (inputs time-major: row `k * b + e` is step
    /// `k` of env `e`) from `state`, zeroing the state of an env before a step whose
    /// `starts[k * b + e]` is 1 (a new episode). Returns the head outputs and the final state.
    pub fn core(
        &self,
        enc: &Encoded,
        stagnation: &Tensor,
        starts: &Tensor,
        t: i64,
        b: i64,
        state: &(Tensor, Tensor),
    ) -> (Outputs, (Tensor, Tensor)) {
        let x = Tensor::cat(&[enc.partial.shallow_clone(), self.stag.forward(stagnation)], 1);
        let layers = match &self.core {
            Core::Lstm(l) => l,
            Core::Mlp(layers) => {
                // No memory: every row at once; the state passes through untouched.
                let y = layers.iter().fold(x, |y, l| l.forward(&y).relu());
                return (self.heads_out(&y, enc), (state.0.shallow_clone(), state.1.shallow_clone()));
            }
        };
        let keep: Tensor = (starts.to_kind(Kind::Float) * -1.0 + 1.0).view([t, b, 1]);
        let (y, last) = lstm_replay(layers, &x, &keep, t, b, state);
        (self.heads_out(&y, enc), last)
    }

    /// The heads on the core's output `y` (`[M, core_hidden]`).
    fn heads_out(&self, y: &Tensor, enc: &Encoded) -> Outputs {
        let z = self.post_norm.forward(&self.post.forward(y)).relu();
        let mut logits: Vec<Tensor> = self.heads.iter().map(|hd| hd.forward(&z)).collect();
        if let (Some(ms), Some(f)) = (&self.motion, &enc.motions) {
            // Joint logits J[r, l] = length head + motion score; the rotation head adds the
            // log-sum over lengths, so p(r) p(l | r) is softmax(rotation head + J) jointly.
            let score =
                ms.mlp_scores(f) + (f * ms.weights.forward(&z).unsqueeze(1)).sum_dim_intlist([-1i64].as_slice(), false, Kind::Float);
            let joint = &logits[1] + score;
            let m = joint.size()[0];
            logits[0] = &logits[0] + joint.view([m, MH_ROTATIONS as i64, MH_LENGTHS as i64]).logsumexp([-1i64].as_slice(), false);
            logits[1] = joint;
            logits[2] = &logits[2] + ms.stop.forward(&f.amax([1i64].as_slice(), false));
        }
        let value = self.value.forward(&z).squeeze_dim(1);
        let collision = match (&self.collision, &enc.depth_feat) {
            (Some(m), Some(d)) => Some(m.forward(d).squeeze_dim(1)),
            _ => None,
        };
        Outputs { logits, value, collision, per_rotation: self.per_rotation() }
    }
}

/// Log-softmax over the admissible entries (`mask` true); inadmissible entries get -inf.
pub fn masked_log_softmax(logits: &Tensor, mask: &Tensor) -> Tensor {
    logits.masked_fill(&mask.logical_not(), f64::NEG_INFINITY).log_softmax(-1, Kind::Float)
}

/// Entropy of each row over the admissible entries only.
pub fn masked_entropy(logp: &Tensor, mask: &Tensor) -> Tensor {
    let safe = logp.masked_fill(&mask.logical_not(), 0.0);
    -(safe.exp() * &safe).masked_fill(&mask.logical_not(), 0.0).sum_dim_intlist([-1i64].as_slice(), false, Kind::Float)
}

/// Number of trainable parameters.
pub fn parameter_count(vs: &nn::VarStore) -> i64 {
    vs.trainable_variables().iter().map(|t| t.numel() as i64).sum()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The layer-by-layer replay gives the outputs, final state and gradients of PyTorch's
    /// LSTM run one step at a time with the state zeroed at episode starts (how the core
    /// ran before, and how `golden.rs` checks `nn::lstm` against PyTorch).
    #[test]
    fn the_lstm_replay_is_the_stepwise_lstm() {
        let vs = nn::VarStore::new(Device::Cpu);
        let (t, b, i, hid) = (7i64, 3i64, 6i64, 5i64);
        let layers = LstmLayer::stack(&(vs.root() / "core"), i, hid, 2);
        let x = Tensor::randn([t, b, i], (Kind::Float, Device::Cpu)).set_requires_grad(true);
        let h0 = Tensor::randn([2, b, hid], (Kind::Float, Device::Cpu));
        let c0 = Tensor::randn([2, b, hid], (Kind::Float, Device::Cpu));
        // Sequence 1 starts an episode at step 3, sequence 2 at steps 0 and 5.
        let mut keep = vec![1f32; (t * b) as usize];
        for (s, e) in [(3, 1), (0, 2), (5, 2)] {
            keep[(s * b + e) as usize] = 0.0;
        }
        let keep = Tensor::from_slice(&keep).view([t, b, 1]);
        let (y, (h, c)) = lstm_replay(&layers, &x.view([t * b, i]), &keep, t, b, &(h0.shallow_clone(), c0.shallow_clone()));
        let flat: Vec<Tensor> = layers.iter().flat_map(|l| [&l.w_ih, &l.w_hh, &l.b_ih, &l.b_hh]).map(Tensor::shallow_clone).collect();
        let (mut hs, mut cs) = (h0, c0);
        let mut outs = Vec::new();
        for s in 0..t {
            let m = keep.get(s).unsqueeze(0);
            let (o, h2, c2) = x.get(s).unsqueeze(1).lstm(&[&hs * &m, &cs * &m], &flat, true, 2, 0.0, true, false, true);
            outs.push(o.squeeze_dim(1));
            (hs, cs) = (h2, c2);
        }
        let y_ref = Tensor::cat(&outs, 0);
        let diff = |a: &Tensor, b: &Tensor| f64::try_from((a - b).abs().max()).unwrap();
        assert!(diff(&y, &y_ref) < 1e-5 && diff(&h, &hs) < 1e-5 && diff(&c, &cs) < 1e-5);
        let w = Tensor::randn([t * b, hid], (Kind::Float, Device::Cpu));
        let wrt: Vec<&Tensor> = flat.iter().chain([&x]).collect();
        let grads = |y: &Tensor, h: &Tensor, c: &Tensor| {
            Tensor::run_backward(&[(y * &w).sum(Kind::Float) + h.sum(Kind::Float) + (c * 0.5).sum(Kind::Float)], &wrt, false, false)
        };
        let (g, g_ref) = (grads(&y, &h, &c), grads(&y_ref, &hs, &cs));
        for (a, r) in g.iter().zip(&g_ref) {
            assert!(diff(a, r) < 1e-5 * (1.0 + f64::try_from(r.abs().max()).unwrap()));
        }
    }

    /// The motion scorer's MLP in pieces of `SCORER_ROWS` states gives every state the
    /// scores and the weights the gradients of the whole batch in one piece.
    #[test]
    fn the_scorer_in_pieces_scores_and_learns_as_in_one() {
        let vs = nn::VarStore::new(Device::Cpu);
        let mlp = Mlp2::new(&(vs.root() / "m"), 5, 32, 1);
        let scorer = MotionScorer {
            mlp,
            weights: nn::linear(vs.root() / "w", 4, 5, Default::default()),
            stop: nn::linear(vs.root() / "s", 5, 2, Default::default()),
        };
        // Two full pieces and a partial one.
        let m = 2 * SCORER_ROWS + 37;
        let f = Tensor::randn([m, MOTIONS as i64, 5], (Kind::Float, Device::Cpu));
        let pieces = scorer.mlp_scores(&f);
        let whole = scorer.mlp.forward(&f).squeeze_dim(-1);
        assert_eq!(pieces.size(), [m, MOTIONS as i64]);
        assert!(f64::try_from((&pieces - &whole).abs().max()).unwrap() < 1e-6);
        let grads = |t: &Tensor| Tensor::run_backward(&[(t * t).mean(Kind::Float)], &[&scorer.mlp.0.ws], false, false).remove(0);
        let (g_pieces, g_whole) = (grads(&scorer.mlp_scores(&f)), grads(&scorer.mlp.forward(&f).squeeze_dim(-1)));
        let scale = f64::try_from(g_whole.abs().max()).unwrap();
        assert!(scale > 0.0);
        assert!(f64::try_from((&g_pieces - &g_whole).abs().max()).unwrap() < 1e-4 * scale);
    }
}
