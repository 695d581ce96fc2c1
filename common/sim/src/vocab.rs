//! Vocabularies: the object types of iTHOR and the relation labels of the scene graphs.
//!
//! Object types are the 118 types of the 120 iTHOR scenes, the sliced and cracked variants
//! the simulator spawns, and `Wall` (an object in ProcTHOR houses, the target of the
//! hanging relations). A layout naming any other type is refused, so the type
//! embedding of the policy always has a fixed, known size.

use serde::{Deserialize, Serialize};

/// Every object type the simulator's iTHOR scenes use, in a fixed order (the index is the
/// type id fed to the type embedding).
pub const OBJECT_TYPES: &[&str] = &[
    "AlarmClock",
    "AluminumFoil",
    "Apple",
    "AppleSliced",
    "ArmChair",
    "BaseballBat",
    "BasketBall",
    "Bathtub",
    "BathtubBasin",
    "Bed",
    "Blinds",
    "Book",
    "Boots",
    "Bottle",
    "Bowl",
    "Box",
    "Bread",
    "BreadSliced",
    "ButterKnife",
    "CD",
    "Cabinet",
    "Candle",
    "CellPhone",
    "Chair",
    "Cloth",
    "CoffeeMachine",
    "CoffeeTable",
    "CounterTop",
    "CreditCard",
    "Cup",
    "Curtains",
    "Desk",
    "DeskLamp",
    "Desktop",
    "DiningTable",
    "DishSponge",
    "DogBed",
    "Drawer",
    "Dresser",
    "Dumbbell",
    "Egg",
    "EggCracked",
    "Faucet",
    "Floor",
    "FloorLamp",
    "Footstool",
    "Fork",
    "Fridge",
    "GarbageBag",
    "GarbageCan",
    "HandTowel",
    "HandTowelHolder",
    "HousePlant",
    "Kettle",
    "KeyChain",
    "Knife",
    "Ladle",
    "Laptop",
    "LaundryHamper",
    "Lettuce",
    "LettuceSliced",
    "LightSwitch",
    "Microwave",
    "Mirror",
    "Mug",
    "Newspaper",
    "Ottoman",
    "Painting",
    "Pan",
    "PaperTowelRoll",
    "Pen",
    "Pencil",
    "PepperShaker",
    "Pillow",
    "Plate",
    "Plunger",
    "Poster",
    "Pot",
    "Potato",
    "PotatoSliced",
    "RemoteControl",
    "RoomDecor",
    "Safe",
    "SaltShaker",
    "ScrubBrush",
    "Shelf",
    "ShelvingUnit",
    "ShowerCurtain",
    "ShowerDoor",
    "ShowerGlass",
    "ShowerHead",
    "SideTable",
    "Sink",
    "SinkBasin",
    "SoapBar",
    "SoapBottle",
    "Sofa",
    "Spatula",
    "Spoon",
    "SprayBottle",
    "Statue",
    "Stool",
    "StoveBurner",
    "StoveKnob",
    "TVStand",
    "TableTopDecor",
    "TeddyBear",
    "Television",
    "TennisRacket",
    "TissueBox",
    "Toaster",
    "Toilet",
    "ToiletPaper",
    "ToiletPaperHanger",
    "Tomato",
    "TomatoSliced",
    "Towel",
    "TowelHolder",
    "VacuumCleaner",
    "Vase",
    "Wall",
    "Watch",
    "WateringCan",
    "Window",
    "WineBottle",
];

/// Index of an object type in [`OBJECT_TYPES`].
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
pub struct ObjectType(pub u16);

impl ObjectType {
    /// Looks a type name up; `None` for a name outside the vocabulary.
    pub fn from_name(name: &str) -> Option<Self> {
        OBJECT_TYPES.iter().position(|t| *t == name).map(|i| ObjectType(i as u16))
    }

    /// The type's name. Panics only for an id that no constructor of this module makes.
    pub fn name(self) -> &'static str {
        OBJECT_TYPES[self.0 as usize]
    }

    /// Whether this type has the given name (cheap comparison for the relation rules).
    pub fn is(self, name: &str) -> bool {
        self.name() == name
    }

    pub fn is_any(self, names: &[&str]) -> bool {
        names.contains(&self.name())
    }
}

/// Relation labels of the LSSG/GSSG edges (the five families of the paper's appendix).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[repr(u8)]
pub enum Relation {
    // (i) support and placement
    SupportedBy = 0,
    Supports,
    On,
    StandingOn,
    SittingOn,
    LyingOn,
    HasOnTop,
    // (ii) hanging (targets are walls, which exist as objects only where a layout has them)
    HangingOn,
    PastingOn,
    EmbedOn,
    FixedOn,
    // (iii) relative position on the same receptacle
    CloseBy,
    Above,
    Below,
    // (iv) connectivity
    ConnectsTo,
    // (v) attachment and component
    AttachOn,
    HasAttachment,
    PartOf,
    HasPart,
}

impl Relation {
    pub const ALL: [Relation; 19] = [
        Relation::SupportedBy,
        Relation::Supports,
        Relation::On,
        Relation::StandingOn,
        Relation::SittingOn,
        Relation::LyingOn,
        Relation::HasOnTop,
        Relation::HangingOn,
        Relation::PastingOn,
        Relation::EmbedOn,
        Relation::FixedOn,
        Relation::CloseBy,
        Relation::Above,
        Relation::Below,
        Relation::ConnectsTo,
        Relation::AttachOn,
        Relation::HasAttachment,
        Relation::PartOf,
        Relation::HasPart,
    ];

    /// Number of relation labels (the number of HGT edge types).
    pub const COUNT: usize = Self::ALL.len();

    pub fn from_index(i: u8) -> Option<Self> {
        Self::ALL.get(i as usize).copied()
    }

    pub fn name(self) -> &'static str {
        match self {
            Relation::SupportedBy => "supported_by",
            Relation::Supports => "supports",
            Relation::On => "on",
            Relation::StandingOn => "standing_on",
            Relation::SittingOn => "sitting_on",
            Relation::LyingOn => "lying_on",
            Relation::HasOnTop => "has_on_top",
            Relation::HangingOn => "hanging_on",
            Relation::PastingOn => "pasting_on",
            Relation::EmbedOn => "embed_on",
            Relation::FixedOn => "fixed_on",
            Relation::CloseBy => "close_by",
            Relation::Above => "above",
            Relation::Below => "below",
            Relation::ConnectsTo => "connects_to",
            Relation::AttachOn => "attach_on",
            Relation::HasAttachment => "has_attachment",
            Relation::PartOf => "part_of",
            Relation::HasPart => "has_part",
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn type_names_round_trip_and_are_unique() {
        let mut seen = std::collections::HashSet::new();
        for (i, name) in OBJECT_TYPES.iter().enumerate() {
            assert!(seen.insert(*name), "duplicate type {name}");
            let t = ObjectType::from_name(name).unwrap();
            assert_eq!(t.0 as usize, i);
            assert_eq!(t.name(), *name);
        }
        assert!(ObjectType::from_name("Spaceship").is_none());
    }

    #[test]
    fn relation_indices_round_trip() {
        for (i, r) in Relation::ALL.iter().enumerate() {
            assert_eq!(*r as usize, i);
            assert_eq!(Relation::from_index(i as u8), Some(*r));
        }
        assert_eq!(Relation::from_index(Relation::COUNT as u8), None);
    }
}
