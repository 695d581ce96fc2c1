use essg_sim::*;
fn main() {
    let dir = std::path::Path::new("/work/shared/data/ithor-kitchens");
    let inter = labels::read_interactions(&dir.join("alfred_interaction_poses_kitchens.json.gz")).unwrap();
    let mut tot = labels::Counts::default();
    let (mut l, mut h) = (0, 0);
    for i in 1..=30 {
        let s = scene::Scene::load(&dir.join(format!("kitchens/FloorPlan{i}.json"))).unwrap();
        let c = labels::check_scene(&s, &Default::default(), &Default::default(), inter.get(&s.name).map(|v| &v[..]).unwrap_or(&[]));
        if let Some(a) = c.at_start {
            tot.add(a);
        }
        l += c.interactions.0;
        h += c.interactions.1;
        println!("{} {:?} {:?}", s.name, c.at_start, c.interactions);
    }
    println!("P {:.3} R {:.3} inter recall {:.3} ({l})", tot.precision(), tot.recall(), h as f64 / l as f64);
}
