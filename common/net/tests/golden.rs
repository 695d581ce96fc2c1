//! Layer tests against golden tensors written by the committed PyTorch script
//! `fixtures/make_fixtures.py` (the same layers written independently in PyTorch): the HGT
//! graph encoder with attention pooling, the depth CNN, the LSTM core and the masked
//! log-softmax and entropy. CI reads the committed fixture; PyTorch is not needed.

use essg_net::graph::{GraphEncoder, GraphTensors};
use essg_net::model::{conv_stack, run_convs};
use essg_net::{masked_entropy, masked_log_softmax, NetConfig};
use std::collections::HashMap;
use std::path::Path;
use tch::{nn, nn::Module, nn::RNN, Device, Kind, Tensor};

fn fixture() -> HashMap<String, Tensor> {
    let p = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/golden.safetensors");
    Tensor::read_safetensors(&p).unwrap_or_else(|e| panic!("{}: {e}", p.display())).into_iter().collect()
}

fn close(a: &Tensor, b: &Tensor, what: &str) {
    assert_eq!(a.size(), b.size(), "{what}: shape");
    let d = (a - b).abs().max().double_value(&[]);
    assert!(d < 1e-4, "{what}: max abs difference {d}");
}

/// Loads the fixture's weights into `vs` by name (the fixture's other tensors are ignored).
fn load_weights(vs: &mut nn::VarStore) {
    vs.load(Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/golden.safetensors")).unwrap();
}

#[test]
fn graph_encoder_matches_pytorch() {
    let f = fixture();
    let mut vs = nn::VarStore::new(Device::Cpu);
    let enc = GraphEncoder::new(&(vs.root() / "g"), &NetConfig::small());
    load_weights(&mut vs);
    let rel = &f["in.rel"];
    let counts: Vec<i64> = (0..essg_sim::vocab::Relation::COUNT as i64).map(|r| rel.eq(r).sum(Kind::Int64).int64_value(&[])).collect();
    let mut offsets = vec![0usize];
    for c in counts {
        offsets.push(offsets.last().unwrap() + c as usize);
    }
    let g = GraphTensors {
        num_graphs: 2,
        rows: None,
        num_edges: rel.size()[0],
        node_type: f["in.node_type"].shallow_clone(),
        node_feat: f["in.node_feat"].shallow_clone(),
        node_graph: f["in.node_graph"].shallow_clone(),
        src: f["in.src"].shallow_clone(),
        dst: f["in.dst"].shallow_clone(),
        rel: rel.shallow_clone(),
        edge_graph: f["in.edge_graph"].shallow_clone(),
        rel_offsets: offsets,
    };
    close(&tch::no_grad(|| enc.forward(&g)), &f["out.graph"], "graph embedding");
}

#[test]
fn depth_cnn_matches_pytorch() {
    let f = fixture();
    let mut vs = nn::VarStore::new(Device::Cpu);
    let cfg = NetConfig::small();
    let convs = conv_stack(&(vs.root() / "d"), 1, &cfg.depth_convs);
    let out = nn::linear(vs.root() / "d" / "out", 32, cfg.depth_dim, Default::default());
    load_weights(&mut vs);
    let d = &f["in.depth"];
    let y = tch::no_grad(|| out.forward(&run_convs(&convs, &(d.clamp(0.0, 10.0) / 10.0))).relu());
    close(&y, &f["out.depth"], "depth features");
}

#[test]
fn lstm_core_matches_pytorch() {
    let f = fixture();
    let mut vs = nn::VarStore::new(Device::Cpu);
    let lstm = nn::lstm(vs.root() / "l", 10, 8, nn::RNNConfig { num_layers: 2, batch_first: true, ..Default::default() });
    load_weights(&mut vs);
    let (y, st) =
        tch::no_grad(|| lstm.seq_init(&f["in.lstm_x"], &nn::LSTMState((f["in.lstm_h0"].shallow_clone(), f["in.lstm_c0"].shallow_clone()))));
    close(&y, &f["out.lstm_y"], "LSTM outputs");
    close(&st.0 .0, &f["out.lstm_h"], "LSTM h");
    close(&st.0 .1, &f["out.lstm_c"], "LSTM c");
}

#[test]
fn masked_distributions_match_pytorch() {
    let f = fixture();
    let mask = f["in.mask"].to_kind(Kind::Bool);
    let lp = masked_log_softmax(&f["in.logits"], &mask);
    close(&lp.masked_fill(&mask.logical_not(), 0.0), &f["out.logp"], "masked log-softmax");
    close(&masked_entropy(&lp, &mask), &f["out.entropy"], "masked entropy");
}
