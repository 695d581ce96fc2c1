//! The agent's global scene graph (GSSG) of the objects it has detected: per track its
//! class, its box, its global visibility (the paper's aggregation of the local
//! visibilities of its sightings) and the positions it was seen from; the relations seen
//! between tracks. Built from detections only: an object the agent never detected is not
//! in it.

use crate::percept::{Detection, Percept, SightModel};
use serde::{Deserialize, Serialize};

/// One detected object.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Track {
    pub track: u64,
    pub class: u16,
    pub min: [f32; 3],
    pub max: [f32; 3],
    /// Global visibility.
    pub g: f32,
    /// Positions it was seen from (centimetres).
    pub from: Vec<(i32, i32)>,
}

impl Track {
    pub fn centre(&self) -> [f32; 3] {
        [(self.min[0] + self.max[0]) / 2.0, (self.min[1] + self.max[1]) / 2.0, (self.min[2] + self.max[2]) / 2.0]
    }
    pub fn max_extent(&self) -> f32 {
        (0..3).map(|k| self.max[k] - self.min[k]).fold(0.0, f32::max)
    }
    /// Whether it was seen from the position holding `(x, z)` already.
    pub fn seen_from(&self, x: f32, z: f32) -> bool {
        self.from.contains(&position_key(x, z))
    }
}

/// The key of a floor position, centimetres.
pub fn position_key(x: f32, z: f32) -> (i32, i32) {
    ((x * 100.0).round() as i32, (z * 100.0).round() as i32)
}

/// The GSSG of the episode so far, tracks in the order first detected.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct SceneMemory {
    pub tracks: Vec<Track>,
    /// Relations seen, as (track index, track index, kind), in the order first seen.
    pub relations: Vec<(u16, u16, u8)>,
}

impl SceneMemory {
    pub fn clear(&mut self) {
        self.tracks.clear();
        self.relations.clear();
    }

    pub fn find(&self, track: u64) -> Option<usize> {
        self.tracks.iter().position(|t| t.track == track)
    }

    /// Integrates the detections of a percept taken at its pose.
    pub fn observe(&mut self, p: &Percept, sight: &SightModel) {
        let key = position_key(p.pose.x, p.pose.z);
        for d in &p.detections {
            self.sighting(d, key, sight);
        }
        for r in &p.relations {
            if let (Some(a), Some(b)) = (self.find(r.a), self.find(r.b)) {
                let e = (a as u16, b as u16, r.kind);
                if !self.relations.contains(&e) {
                    self.relations.push(e);
                }
            }
        }
    }

    fn sighting(&mut self, d: &Detection, key: (i32, i32), sight: &SightModel) {
        let v = d.visibility.clamp(0.0, 1.0);
        match self.find(d.track) {
            None => self.tracks.push(Track { track: d.track, class: d.class, min: d.min, max: d.max, g: v, from: vec![key] }),
            Some(i) => {
                let t = &mut self.tracks[i];
                let again = t.from.contains(&key);
                if again && sight.redundancy_control {
                    return;
                }
                if !again {
                    t.from.push(key);
                }
                t.g = sight.aggregate(t.g, true, v);
                (t.min, t.max) = (d.min, d.max);
            }
        }
    }

    /// Tracks still below tau.
    pub fn below<'a>(&'a self, sight: &'a SightModel) -> impl Iterator<Item = &'a Track> + 'a {
        self.tracks.iter().filter(move |t| t.g < sight.tau)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sight() -> SightModel {
        SightModel::paper()
    }

    #[test]
    fn sightings_aggregate_once_per_position() {
        let det = Detection { track: 7, class: 3, min: [0.0; 3], max: [0.2; 3], visibility: 0.5 };
        let mut m = SceneMemory::default();
        let mut p = Percept { detections: vec![det], ..Percept::default() };
        m.observe(&p, &sight());
        assert_eq!(m.tracks[0].g, 0.5);
        m.observe(&p, &sight());
        assert_eq!(m.tracks[0].g, 0.5, "the same position adds nothing");
        p.pose.x = 0.25;
        m.observe(&p, &sight());
        assert!((m.tracks[0].g - 0.75).abs() < 1e-6);
        assert_eq!(m.below(&sight()).count(), 1);
    }
}
