//! Soft visibility, global aggregation with redundancy control, relations on real
//! kitchens, and the visibility model against the simulator's labels.

use crate::support;

use essg_sim::cache::CacheParams;
use essg_sim::graph::{GlobalGraph, GraphParams};
use essg_sim::labels;
use essg_sim::relations::extract;
use essg_sim::vocab::Relation;
use proptest::prelude::*;

proptest! {
    #![proptest_config(ProptestConfig { cases: 3000, ..ProptestConfig::default() })]

    #[test]
    fn soft_visibility_is_bounded_and_monotone(d in 0.0f32..20.0, dd in 0.001f32..5.0, s in 0.0f32..4.0, ds in 0.001f32..2.0) {
        let p = GraphParams::default();
        let v = p.soft_visibility(d, s);
        prop_assert!(v > 0.0 && v < 1.0);
        prop_assert!(p.soft_visibility(d + dd, s) < v, "farther must be less visible");
        prop_assert!(p.soft_visibility(d, s + ds) > v, "larger must be more visible");
    }

    #[test]
    fn aggregation_is_bounded_monotone_and_redundancy_controlled(
        obs in prop::collection::vec((0u16..6, 0u32..5, 0.0f32..1.0), 1..60), alpha in 0.5f32..=1.0) {
        let p = GraphParams { alpha, ..GraphParams::default() };
        let mut g = GlobalGraph::new(6, 5, &[0, 1, 2, 3, 4, 5], 0);
        let mut seen_pairs = std::collections::HashSet::new();
        for &(o, pos, l) in &obs {
            let before = g.g[o as usize];
            let fresh = seen_pairs.insert((o, pos));
            g.observe(&p, pos, &[(o, l)], &[]);
            let after = g.g[o as usize];
            prop_assert!((0.0..=1.0).contains(&after));
            prop_assert!(after >= before - 1e-6, "global visibility decreased");
            if !fresh {
                prop_assert_eq!(after, before, "re-observation from the same position changed it");
            }
            prop_assert!(g.node_recall() <= 1.0);
        }
        prop_assert_eq!(g.diversity as usize, seen_pairs.len());
    }
}

#[test]
fn first_sighting_sets_g_and_updates_follow_the_paper() {
    let p = GraphParams::default();
    let mut g = GlobalGraph::new(2, 3, &[0, 1], 0);
    g.observe(&p, 0, &[(0, 0.5)], &[]);
    assert_eq!(g.g[0], 0.5);
    g.observe(&p, 1, &[(0, 0.6)], &[]);
    assert!((g.g[0] - (1.0 - 0.5 * 0.4)).abs() < 1e-6);
    assert_eq!(g.n_discovered, 1, "0.8 reaches tau");
    let reference = GraphParams { alpha: 0.9, ..GraphParams::default() };
    let mut h = GlobalGraph::new(2, 3, &[0, 1], 0);
    h.observe(&reference, 0, &[(0, 0.5)], &[]);
    h.observe(&reference, 1, &[(0, 0.6)], &[]);
    assert!((h.g[0] - (1.0 - 0.5 * (1.0 - 0.54))).abs() < 1e-6);
    let off = GraphParams { redundancy_control: false, ..GraphParams::default() };
    let mut r = GlobalGraph::new(1, 1, &[0], 0);
    r.observe(&off, 0, &[(0, 0.5)], &[]);
    r.observe(&off, 0, &[(0, 0.5)], &[]);
    assert!((r.g[0] - 0.75).abs() < 1e-6, "without redundancy control rotations in place count");
}

fn edges_of(n: u32) -> (essg_sim::scene::Scene, Vec<(u32, u32, Relation)>) {
    let s = support::kitchen(n);
    let all: Vec<u32> = (0..s.objects.len() as u32).collect();
    let e = extract(&s, &all);
    (s, e)
}

#[test]
fn relations_on_real_kitchens() {
    let mut families = std::collections::HashSet::new();
    for n in 1..=30 {
        let (s, e) = edges_of(n);
        let name = |i: u32| s.objects[i as usize].kind.name();
        for &(a, b, r) in &e {
            families.insert(r);
            // Every directed relation with an inverse has it.
            let inverse = match r {
                Relation::SupportedBy => Some(Relation::Supports),
                Relation::PartOf => Some(Relation::HasPart),
                Relation::AttachOn => Some(Relation::HasAttachment),
                Relation::Above => Some(Relation::Below),
                Relation::CloseBy => Some(Relation::CloseBy),
                Relation::ConnectsTo => Some(Relation::ConnectsTo),
                Relation::On | Relation::StandingOn | Relation::SittingOn | Relation::LyingOn => Some(Relation::HasOnTop),
                _ => None,
            };
            if let Some(inv) = inverse {
                assert!(e.contains(&(b, a, inv)), "{}: {} {} {} has no inverse", s.name, name(a), r.name(), name(b));
            }
            if r == Relation::SupportedBy {
                assert!(s.objects[b as usize].bbox.max.y <= s.objects[a as usize].bbox.min.y + 0.03 + 1e-4);
            }
            if r == Relation::SittingOn {
                assert!(["Mug", "Cup", "Pan", "Bottle"].contains(&name(a)));
            }
        }
        // Things rest on counters in every kitchen, and the faucet is attached to the sink.
        assert!(
            e.iter().any(|&(a, b, r)| r == Relation::SupportedBy && name(b) == "CounterTop" && name(a) != "CounterTop"),
            "{}: nothing on a counter",
            s.name
        );
    }
    for r in [
        Relation::SupportedBy,
        Relation::On,
        Relation::SittingOn,
        Relation::CloseBy,
        Relation::AttachOn,
        Relation::PartOf,
        Relation::ConnectsTo,
    ] {
        assert!(families.contains(&r), "relation {} never fires on the real kitchens", r.name());
    }
}

#[test]
fn hanging_relations_fire_on_layouts_with_walls() {
    let mut s = support::kitchen(1);
    let wall = essg_sim::scene::SceneObject {
        id: "Wall|east".into(),
        kind: essg_sim::vocab::ObjectType::from_name("Wall").unwrap(),
        bbox: essg_sim::geom::Aabb::from_center_size(essg_sim::geom::Vec3::new(2.36, 1.3, -0.2), essg_sim::geom::Vec3::new(0.05, 2.6, 5.4)),
        parents: vec![],
        pickupable: false,
        receptacle: false,
        openable: false,
        is_open: false,
    };
    s.objects.push(wall);
    let w = s.objects.len() as u32 - 1;
    let sw = s.object_index("LightSwitch|+02.33|+01.31|-00.16").unwrap();
    let e = extract(&s, &[sw, w]);
    assert!(e.contains(&(sw, w, Relation::FixedOn)), "{e:?}");
    assert!(e.contains(&(sw, w, Relation::AttachOn)) && e.contains(&(w, sw, Relation::HasAttachment)));
}

/// The visibility model against the simulator's labels (figures in the README).
#[test]
fn visibility_model_agrees_with_simulator_labels() {
    let inter = labels::read_interactions(&support::data_dir().join("alfred_interaction_poses_kitchens.json.gz")).unwrap();
    let p = CacheParams::paper();
    let mut at = labels::Counts::default();
    let (mut n, mut hit) = (0, 0);
    for k in 1..=30 {
        let s = support::kitchen(k);
        let c = labels::check_scene(&s, &p.lattice, &p.view, inter.get(&s.name).map(|v| &v[..]).unwrap_or(&[]));
        if let Some(x) = c.at_start {
            at.add(x);
        }
        n += c.interactions.0;
        hit += c.interactions.1;
    }
    let rec = hit as f64 / n as f64;
    eprintln!("at start: precision {:.3} recall {:.3}; interactions: recall {rec:.3} of {n}", at.precision(), at.recall());
    assert!(n > 20_000, "interaction samples read: {n}");
    assert!(at.precision() >= 0.88, "precision {:.3}", at.precision());
    assert!(at.recall() >= 0.79, "recall {:.3}", at.recall());
    assert!(rec >= 0.87, "interaction recall {rec:.3}");
    // The 3-D distance, kept as an option, agrees less (figures in the README).
    let mut v3 = p.view.clone();
    v3.distance_metric = essg_sim::visibility::DistanceMetric::Euclidean;
    let mut at3 = labels::Counts::default();
    for k in 1..=30 {
        if let Some(x) = labels::check_scene(&support::kitchen(k), &p.lattice, &v3, &[]).at_start {
            at3.add(x);
        }
    }
    assert!(at3.recall() < at.recall(), "3-D distance recall {:.3}", at3.recall());
}
