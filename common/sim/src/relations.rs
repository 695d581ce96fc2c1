//! Relation extraction: the LSSG edges of one view, from the boxes, types and receptacle
//! links of the visible objects, by the rule-based heuristics of the paper's appendix with
//! the thresholds of the authors' code (`../shared/docs/reference-notes.md`).
//!
//! Five families, each directed with its inverse where the paper has one:
//! (i) support `supported_by`/`supports` and placement `on`/`standing_on`/`sitting_on`/
//! `lying_on` with inverse `has_on_top`; (ii) hanging onto a wall (`hanging_on`,
//! `pasting_on`, `embed_on`, `fixed_on`); (iii) relative position of objects sharing a
//! receptacle (`close_by`, `above`/`below`); (iv) `connects_to` between adjacent furniture of
//! one type; (v) attachment `attach_on`/`has_attachment` and component `part_of`/`has_part`.
//!
//! iTHOR scenes have no wall objects, so family (ii) fires only in layouts that contain
//! `Wall` boxes (ProcTHOR houses); this matches the simulator metadata the paper used.

use crate::geom::Aabb;
use crate::scene::{Scene, SceneObject};
use crate::vocab::Relation;

/// A directed, labelled edge between two objects of a scene.
pub type Edge = (u32, u32, Relation);

const SUPPORTERS: &[&str] = &[
    "Floor",
    "Wall",
    "CounterTop",
    "Cabinet",
    "Drawer",
    "Fridge",
    "Sink",
    "Shelf",
    "SideTable",
    "DiningTable",
    "Chair",
    "ShelvingUnit",
    "StoveBurner",
    "Stool",
];
const SUPPORT_GAP: (f32, f32) = (-0.03, 0.05);
const PLACEMENT_MAX_GAP: f32 = 0.3;
const CLOSE_BY: f32 = 0.5;
const ABOVE_XZ: f32 = 0.1;
const ABOVE_DY: f32 = 0.05;
const CONNECT_TYPES: &[&str] = &["Cabinet", "Shelf", "Drawer", "SideTable", "ShelvingUnit"];
const CONNECT_DIST: f32 = 0.2;
const ATTACH_DIST: f32 = 0.15;
const COMPONENT_DIST: f32 = 0.3;
const HANG_DIST: f32 = 0.15;

fn placement_label(b: &SceneObject, a: &SceneObject) -> Relation {
    let (bt, at) = (b.kind, a.kind);
    if bt.is_any(&["Statue", "Vase"]) && at.is_any(&["Desk", "Shelf", "CounterTop", "Cabinet"]) {
        Relation::StandingOn
    } else if bt.is_any(&["DishSponge", "Pillow", "TeddyBear"]) && at.is_any(&["Sofa", "Bed"]) {
        Relation::LyingOn
    } else if bt.is_any(&["Mug", "Cup", "Pan", "Bottle"]) {
        Relation::SittingOn
    } else {
        Relation::On
    }
}

fn hanging_label(b: &SceneObject) -> Option<Relation> {
    let t = b.kind;
    if t.is_any(&["Mirror", "Painting"]) {
        Some(Relation::HangingOn)
    } else if t.is_any(&["Poster"]) {
        Some(Relation::PastingOn)
    } else if t.is("Window") {
        Some(Relation::EmbedOn)
    } else if t.is("LightSwitch") {
        Some(Relation::FixedOn)
    } else {
        None
    }
}

fn center_dist(a: &Aabb, b: &Aabb) -> f32 {
    (a.center() - b.center()).norm()
}

fn box_gap(a: &Aabb, b: &Aabb) -> f32 {
    let dx = (a.min.x - b.max.x).max(b.min.x - a.max.x).max(0.0);
    let dy = (a.min.y - b.max.y).max(b.min.y - a.max.y).max(0.0);
    let dz = (a.min.z - b.max.z).max(b.min.z - a.max.z).max(0.0);
    (dx * dx + dy * dy + dz * dz).sqrt()
}

fn attachment_pair(b: &SceneObject, a: &SceneObject) -> bool {
    let (bt, at) = (b.kind, a.kind);
    (bt.is("Faucet") && at.is_any(&["Sink", "SinkBasin"]))
        || (bt.is("StoveKnob") && at.is("StoveBurner"))
        || (bt.is("Button") && at.is("CoffeeMachine"))
        || (bt.is("LightSwitch") && at.is("Wall"))
}

fn component_pair(b: &SceneObject, a: &SceneObject) -> bool {
    let (bt, at) = (b.kind, a.kind);
    (bt.is("Drawer") && at.is_any(&["CounterTop", "Cabinet", "SideTable", "Desk"])) || (bt.is("StoveKnob") && at.is("StoveBurner"))
}

/// The edges among `visible` objects (object indices of `scene`), sorted and unique.
pub fn extract(scene: &Scene, visible: &[u32]) -> Vec<Edge> {
    let mut edges = Vec::new();
    for &bi in visible {
        let b = &scene.objects[bi as usize];
        for &ai in visible {
            if ai == bi {
                continue;
            }
            let a = &scene.objects[ai as usize];
            let (bb, ab) = (&b.bbox, &a.bbox);
            // (i) support and placement: B rests on A.
            if a.kind.is_any(SUPPORTERS) && bb.inside_xz(ab, 0.0) {
                let gap = bb.min.y - ab.max.y;
                if gap > SUPPORT_GAP.0 && gap < SUPPORT_GAP.1 {
                    edges.push((bi, ai, Relation::SupportedBy));
                    edges.push((ai, bi, Relation::Supports));
                }
                if gap > SUPPORT_GAP.0 && gap < PLACEMENT_MAX_GAP {
                    edges.push((bi, ai, placement_label(b, a)));
                    edges.push((ai, bi, Relation::HasOnTop));
                }
            }
            // (ii) hanging onto a wall.
            if a.kind.is("Wall") && box_gap(bb, ab) < HANG_DIST {
                if let Some(r) = hanging_label(b) {
                    edges.push((bi, ai, r));
                }
            }
            // (iii) relative position on a shared receptacle.
            if bi < ai && b.parents.iter().any(|p| a.parents.contains(p)) {
                if center_dist(bb, ab) < CLOSE_BY {
                    edges.push((bi, ai, Relation::CloseBy));
                    edges.push((ai, bi, Relation::CloseBy));
                }
                let (cb, ca) = (bb.center(), ab.center());
                let dxz = ((cb.x - ca.x).powi(2) + (cb.z - ca.z).powi(2)).sqrt();
                if dxz < ABOVE_XZ && (cb.y - ca.y).abs() > ABOVE_DY {
                    let (hi, lo) = if cb.y > ca.y { (bi, ai) } else { (ai, bi) };
                    edges.push((hi, lo, Relation::Above));
                    edges.push((lo, hi, Relation::Below));
                }
            }
            // (iv) connectivity between adjacent furniture of one type.
            if bi < ai && a.kind == b.kind && a.kind.is_any(CONNECT_TYPES) && center_dist(bb, ab) < CONNECT_DIST {
                edges.push((bi, ai, Relation::ConnectsTo));
                edges.push((ai, bi, Relation::ConnectsTo));
            }
            // (v) attachment and component.
            if attachment_pair(b, a) && box_gap(bb, ab) < ATTACH_DIST {
                edges.push((bi, ai, Relation::AttachOn));
                edges.push((ai, bi, Relation::HasAttachment));
            }
            if component_pair(b, a) && box_gap(bb, ab) < COMPONENT_DIST {
                edges.push((bi, ai, Relation::PartOf));
                edges.push((ai, bi, Relation::HasPart));
            }
        }
    }
    edges.sort_unstable_by_key(|&(s, d, r)| (s, d, r as u8));
    edges.dedup();
    edges
}
