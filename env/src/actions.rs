//! Action sets: how an agent's action index becomes the NES pad byte.

use crate::EnvError;

/// Pad byte bits, as the peer's JoypadSpace maps button names.
pub mod button {
    /// D-pad right.
    pub const RIGHT: u8 = 0x80;
    /// D-pad left.
    pub const LEFT: u8 = 0x40;
    /// D-pad down.
    pub const DOWN: u8 = 0x20;
    /// D-pad up.
    pub const UP: u8 = 0x10;
    /// Start.
    pub const START: u8 = 0x08;
    /// Select.
    pub const SELECT: u8 = 0x04;
    /// B (dash / fireball in SMB).
    pub const B: u8 = 0x02;
    /// A (jump in SMB).
    pub const A: u8 = 0x01;
}

/// gym-super-mario-bros `RIGHT_ONLY`.
pub const RIGHT_ONLY: &[&[&str]] = &[
    &["NOOP"],
    &["right"],
    &["right", "A"],
    &["right", "B"],
    &["right", "A", "B"],
];
/// gym-super-mario-bros `SIMPLE_MOVEMENT`.
pub const SIMPLE_MOVEMENT: &[&[&str]] = &[
    &["NOOP"],
    &["right"],
    &["right", "A"],
    &["right", "B"],
    &["right", "A", "B"],
    &["A"],
    &["left"],
];
/// gym-super-mario-bros `COMPLEX_MOVEMENT`.
pub const COMPLEX_MOVEMENT: &[&[&str]] = &[
    &["NOOP"],
    &["right"],
    &["right", "A"],
    &["right", "B"],
    &["right", "A", "B"],
    &["A"],
    &["left"],
    &["left", "A"],
    &["left", "B"],
    &["left", "A", "B"],
    &["down"],
    &["up"],
];
/// The DDQN blog's two actions: run right, jump right.
pub const RIGHT_JUMP: &[&[&str]] = &[&["right"], &["right", "A"]];
/// The 14 combinations of the DQN-vs-NEAT seed (6 keys: left, right, up, down, jump, dash).
pub const NEAT_14: &[&[&str]] = &[
    &["NOOP"],
    &["right"],
    &["right", "A"],
    &["right", "B"],
    &["right", "A", "B"],
    &["A"],
    &["left"],
    &["left", "A"],
    &["left", "B"],
    &["left", "A", "B"],
    &["down"],
    &["up"],
    &["B"],
    &["A", "B"],
];

/// Pad byte of one button name (the peer's names: `right left down up start select B A NOOP`).
pub fn button_bit(name: &str) -> Result<u8, EnvError> {
    Ok(match name {
        "right" => button::RIGHT,
        "left" => button::LEFT,
        "down" => button::DOWN,
        "up" => button::UP,
        "start" => button::START,
        "select" => button::SELECT,
        "B" | "b" => button::B,
        "A" | "a" => button::A,
        "NOOP" | "noop" => 0,
        other => {
            return Err(EnvError::UnknownButton(other.to_owned()));
        }
    })
}

/// A list of button combinations; action `i` presses `pads()[i]`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ActionSet {
    name: String,
    pads: Vec<u8>,
}

impl ActionSet {
    /// Builds a set from button-name combinations.
    pub fn from_combos<S: AsRef<str>>(name: &str, combos: &[Vec<S>]) -> Result<Self, EnvError> {
        if combos.is_empty() {
            return Err(EnvError::EmptyActionSet);
        }
        let mut pads = Vec::with_capacity(combos.len());
        for combo in combos {
            let mut pad = 0u8;
            for b in combo {
                pad |= button_bit(b.as_ref())?;
            }
            pads.push(pad);
        }
        Ok(Self {
            name: name.to_owned(),
            pads,
        })
    }

    fn from_table(name: &str, table: &[&[&str]]) -> Self {
        let combos: Vec<Vec<&str>> = table.iter().map(|c| c.to_vec()).collect();
        // The built-in tables only use valid names; a failure here is a programming error
        // caught by the unit tests.
        Self::from_combos(name, &combos).unwrap_or_else(|_| Self {
            name: name.to_owned(),
            pads: vec![0],
        })
    }

    /// A built-in set by name: `right-only`, `simple`, `complex`, `right-jump`, `neat-14`.
    pub fn named(name: &str) -> Result<Self, EnvError> {
        let table = match name {
            "right-only" | "right_only" => RIGHT_ONLY,
            "simple" | "simple-movement" => SIMPLE_MOVEMENT,
            "complex" | "complex-movement" => COMPLEX_MOVEMENT,
            "right-jump" | "right_jump" => RIGHT_JUMP,
            "neat-14" | "neat14" => NEAT_14,
            other => return Err(EnvError::UnknownActionSet(other.to_owned())),
        };
        Ok(Self::from_table(name, table))
    }

    /// The name the set was built with.
    pub fn name(&self) -> &str {
        &self.name
    }
    /// Number of actions.
    pub fn len(&self) -> usize {
        self.pads.len()
    }
    /// Whether the set has no actions (never true for a constructed set).
    pub fn is_empty(&self) -> bool {
        self.pads.is_empty()
    }
    /// Each action as its buttons joined by `+` (`right+A`), `NOOP` for none: for legends
    /// and network drawings.
    pub fn labels(&self) -> Vec<String> {
        const NAMES: [(u8, &str); 8] = [
            (button::LEFT, "left"),
            (button::RIGHT, "right"),
            (button::UP, "up"),
            (button::DOWN, "down"),
            (button::A, "A"),
            (button::B, "B"),
            (button::START, "start"),
            (button::SELECT, "select"),
        ];
        self.pads
            .iter()
            .map(|&pad| {
                let names: Vec<&str> = NAMES
                    .iter()
                    .filter(|(bit, _)| pad & bit != 0)
                    .map(|(_, n)| *n)
                    .collect();
                if names.is_empty() {
                    "NOOP".to_owned()
                } else {
                    names.join("+")
                }
            })
            .collect()
    }

    /// Pad byte of each action, indexed by action (`button` bits ORed).
    pub fn pads(&self) -> &[u8] {
        &self.pads
    }

    /// Pad byte of action `index`, or an error naming the valid range.
    pub fn pad(&self, index: usize) -> Result<u8, EnvError> {
        self.pads
            .get(index)
            .copied()
            .ok_or(EnvError::ActionOutOfRange {
                index,
                len: self.pads.len(),
                set: self.name.clone(),
            })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn labels_name_each_action_s_buttons() {
        let l = ActionSet::named("neat-14").unwrap().labels();
        assert_eq!(l.len(), 14);
        assert_eq!(&l[..3], ["NOOP", "right", "right+A"]);
        assert_eq!(l[9], "left+A+B");
    }

    #[test]
    fn simple_movement_matches_peer_order_and_bits() {
        let s = ActionSet::named("simple").unwrap();
        assert_eq!(s.pads(), &[0x00, 0x80, 0x81, 0x82, 0x83, 0x01, 0x40]);
        assert_eq!(ActionSet::named("right-only").unwrap().len(), 5);
        assert_eq!(ActionSet::named("complex").unwrap().len(), 12);
        assert_eq!(
            ActionSet::named("right-jump").unwrap().pads(),
            &[0x80, 0x81]
        );
        assert_eq!(ActionSet::named("neat-14").unwrap().len(), 14);
    }

    #[test]
    fn bad_names_and_indices_are_errors() {
        assert!(matches!(
            ActionSet::named("nope"),
            Err(EnvError::UnknownActionSet(_))
        ));
        let err = ActionSet::from_combos("c", &[vec!["jump"]]).unwrap_err();
        assert!(err.to_string().contains("jump"));
        let s = ActionSet::named("simple").unwrap();
        let err = s.pad(7).unwrap_err();
        assert!(err.to_string().contains("0..7"), "{err}");
    }

    #[test]
    fn custom_combos_or_buttons() {
        let s = ActionSet::from_combos("mine", &[vec!["left", "B"], vec!["down", "A"]]).unwrap();
        assert_eq!(s.pads(), &[0x42, 0x21]);
    }
}
