//! Action spaces of the paper and the curriculum stages that mask them.
//!
//! - `SH16`: 8 rotations (45 degrees) x 2 lengths {0, 0.3 m}; (0, 0) is Stop.
//! - `SH504`: 24 rotations (15 degrees) x 21 lengths {0, 0.1, ..., 2.0 m}; (0, 0) is Stop.
//! - `MH`: three heads, rotation (24), length (21) and Stop (2); rotation 0 with length 0
//!   and no Stop is the idle action, which does not end the episode.
//!
//! Motions are move-first: translate along the current heading, then turn by the rotation
//! (relative, `new = (heading + rotation) mod 360`). The curriculum stages (paper, table of
//! curriculum stages) restrict SH504 and MH to 16, 48, 160 and 504 motions; Stop stays
//! available throughout.

use serde::{Deserialize, Serialize};

#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ActionSpace {
    Sh16,
    Sh504,
    Mh,
}

/// An action as the policy emits it: an index for SH, three head choices for MH.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum Action {
    Single(u16),
    Multi { rotation: u8, length: u8, stop: bool },
}

/// What an action does, in the environment's terms.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Command {
    pub stop: bool,
    /// Translation length in metres.
    pub length: f32,
    /// Rotation in degrees (a multiple of 15).
    pub rotation_deg: u16,
}

pub const MH_ROTATIONS: usize = 24;
pub const MH_LENGTHS: usize = 21;
pub const LENGTH_STEP: f32 = 0.1;
const SH16_LENGTHS: [f32; 2] = [0.0, 0.3];

/// Admissible length indices (of the 21) per curriculum stage.
const STAGE_LENGTHS: [&[u8]; 4] = [
    &[0, 3],
    &[0, 3, 7, 12, 16, 20],
    &[0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15, 16, 17, 18, 20],
    &[0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15, 16, 17, 18, 19, 20],
];
pub const NUM_STAGES: u8 = 4;

impl ActionSpace {
    pub fn parse(s: &str) -> Option<Self> {
        match s.to_ascii_lowercase().as_str() {
            "sh16" => Some(Self::Sh16),
            "sh504" => Some(Self::Sh504),
            "mh" | "mh504" => Some(Self::Mh),
            _ => None,
        }
    }

    pub fn name(self) -> &'static str {
        match self {
            Self::Sh16 => "sh16",
            Self::Sh504 => "sh504",
            Self::Mh => "mh",
        }
    }

    /// Number of logits of the single head (SH) or of the rotation and length heads (MH).
    pub fn head_sizes(self) -> Vec<usize> {
        match self {
            Self::Sh16 => vec![16],
            Self::Sh504 => vec![MH_ROTATIONS * MH_LENGTHS],
            Self::Mh => vec![MH_ROTATIONS, MH_LENGTHS, 2],
        }
    }

    /// Smallest rotation step of the space, degrees.
    pub fn rotation_step(self) -> u16 {
        match self {
            Self::Sh16 => 45,
            _ => 15,
        }
    }

    /// Decodes an action; `None` if it does not belong to this space.
    pub fn decode(self, a: Action) -> Option<Command> {
        match (self, a) {
            (Self::Sh16, Action::Single(i)) if i < 16 => {
                let (r, l) = (i / 2, i % 2);
                Some(Command { stop: i == 0, length: SH16_LENGTHS[l as usize], rotation_deg: r * 45 })
            }
            (Self::Sh504, Action::Single(i)) if (i as usize) < MH_ROTATIONS * MH_LENGTHS => {
                let (r, l) = (i / MH_LENGTHS as u16, i % MH_LENGTHS as u16);
                Some(Command { stop: i == 0, length: l as f32 * LENGTH_STEP, rotation_deg: r * 15 })
            }
            (Self::Mh, Action::Multi { rotation, length, stop })
                if (rotation as usize) < MH_ROTATIONS && (length as usize) < MH_LENGTHS =>
            {
                Some(Command { stop, length: length as f32 * LENGTH_STEP, rotation_deg: rotation as u16 * 15 })
            }
            _ => None,
        }
    }

    /// The Stop action of the space.
    pub fn stop(self) -> Action {
        match self {
            Self::Mh => Action::Multi { rotation: 0, length: 0, stop: true },
            _ => Action::Single(0),
        }
    }

    /// All admissible motions (non-Stop actions) at a curriculum stage (1..=4; SH16 has
    /// no curriculum and ignores it).
    pub fn motions(self, stage: u8) -> Vec<Action> {
        let m = StageMask::new(self, stage);
        match self {
            Self::Sh16 => (1..16).map(Action::Single).collect(),
            Self::Sh504 => (1..(MH_ROTATIONS * MH_LENGTHS) as u16).filter(|&i| m.single[i as usize]).map(Action::Single).collect(),
            Self::Mh => {
                let mut v = Vec::new();
                for r in 0..MH_ROTATIONS as u8 {
                    for l in 0..MH_LENGTHS as u8 {
                        if m.rotation[r as usize] && m.length[l as usize] {
                            v.push(Action::Multi { rotation: r, length: l, stop: false });
                        }
                    }
                }
                v
            }
        }
    }

    /// Whether an action is admissible under a stage's mask.
    pub fn admissible(self, a: Action, m: &StageMask) -> bool {
        match (self, a) {
            (Self::Sh16, Action::Single(i)) => i < 16,
            (Self::Sh504, Action::Single(i)) => m.single.get(i as usize).copied().unwrap_or(false),
            (Self::Mh, Action::Multi { rotation, length, .. }) => {
                m.rotation.get(rotation as usize).copied().unwrap_or(false) && m.length.get(length as usize).copied().unwrap_or(false)
            }
            _ => false,
        }
    }
}

/// Logit masks of a curriculum stage (true = admissible).
#[derive(Clone, Debug, PartialEq)]
pub struct StageMask {
    /// SH: one entry per atomic action (16 or 504).
    pub single: Vec<bool>,
    /// MH rotation head (24) and length head (21); the Stop head is never masked.
    pub rotation: Vec<bool>,
    pub length: Vec<bool>,
}

impl StageMask {
    /// The mask of `stage` (clamped to 1..=4). SH16 is never masked.
    pub fn new(space: ActionSpace, stage: u8) -> StageMask {
        let st = stage.clamp(1, NUM_STAGES) as usize - 1;
        let rotation: Vec<bool> = (0..MH_ROTATIONS).map(|r| st == 3 || r % 3 == 0).collect();
        let length: Vec<bool> = (0..MH_LENGTHS as u8).map(|l| STAGE_LENGTHS[st].contains(&l)).collect();
        let single = match space {
            ActionSpace::Sh16 => vec![true; 16],
            _ => (0..MH_ROTATIONS * MH_LENGTHS).map(|i| rotation[i / MH_LENGTHS] && length[i % MH_LENGTHS]).collect(),
        };
        StageMask { single, rotation, length }
    }

    /// Number of admissible motions (rotation x length combinations, Stop not counted
    /// separately: for SH it is the (0, 0) entry, for MH the (0, 0) combination is idle).
    pub fn num_motions(&self) -> usize {
        self.rotation.iter().filter(|&&r| r).count() * self.length.iter().filter(|&&l| l).count()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn stage_sizes_follow_the_paper_table() {
        for (stage, n) in [(1, 16), (2, 48), (3, 160), (4, 504)] {
            let m = StageMask::new(ActionSpace::Mh, stage);
            assert_eq!(m.num_motions(), n, "stage {stage}");
            let s = StageMask::new(ActionSpace::Sh504, stage);
            assert_eq!(s.single.iter().filter(|&&b| b).count(), n);
            assert!(s.single[0], "Stop stays admissible");
        }
        // Stage 3 excludes 1.9 m; stages grow monotonically.
        let s3 = StageMask::new(ActionSpace::Mh, 3);
        assert!(!s3.length[19] && s3.length[20]);
        for st in 1..4 {
            let a = StageMask::new(ActionSpace::Mh, st);
            let b = StageMask::new(ActionSpace::Mh, st + 1);
            assert!(a.length.iter().zip(&b.length).all(|(x, y)| !x || *y));
            assert!(a.rotation.iter().zip(&b.rotation).all(|(x, y)| !x || *y));
        }
    }

    #[test]
    fn decoding_matches_the_action_tables() {
        let sh16 = ActionSpace::Sh16;
        assert!(sh16.decode(Action::Single(0)).unwrap().stop);
        let c = sh16.decode(Action::Single(3)).unwrap();
        assert_eq!((c.rotation_deg, c.length, c.stop), (45, 0.3, false));
        assert!(sh16.decode(Action::Single(16)).is_none());
        let c = ActionSpace::Sh504.decode(Action::Single(21 * 23 + 20)).unwrap();
        assert_eq!(c.rotation_deg, 345);
        assert!((c.length - 2.0).abs() < 1e-6);
        let idle = ActionSpace::Mh.decode(Action::Multi { rotation: 0, length: 0, stop: false }).unwrap();
        assert!(!idle.stop && idle.length == 0.0 && idle.rotation_deg == 0);
        assert!(ActionSpace::Mh.decode(Action::Single(1)).is_none());
        assert_eq!(ActionSpace::Mh.motions(4).len(), 504);
        assert_eq!(ActionSpace::Sh16.motions(1).len(), 15);
        assert_eq!(ActionSpace::Sh504.motions(1).len(), 15);
    }
}
