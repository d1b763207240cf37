//! Errors of the environment crate.

/// Everything that can go wrong building or stepping an environment.
#[derive(Debug, thiserror::Error)]
pub enum EnvError {
    /// A button name that is not one of the peer's names (carried).
    #[error("unknown button '{0}': use right, left, down, up, start, select, A, B or NOOP")]
    UnknownButton(String),
    /// An action set built from no button combinations.
    #[error("an action set needs at least one button combination")]
    EmptyActionSet,
    /// An action-set name that is not built in (carried).
    #[error(
        "unknown action set '{0}': use right-only, simple, complex, right-jump, neat-14, or a list of button combinations"
    )]
    UnknownActionSet(String),
    /// An action index not below the set's length.
    #[error("action {index} is out of range for action set '{set}': valid actions are 0..{len}")]
    ActionOutOfRange {
        /// The requested action index.
        index: usize,
        /// Number of actions in the set; valid indices are `0..len`.
        len: usize,
        /// Name of the action set.
        set: String,
    },
    /// A stage name or number outside worlds 1-8, stages 1-4 (carried).
    #[error("unknown stage '{0}': use W-S with world 1-8 and stage 1-4, e.g. 1-1")]
    UnknownStage(String),
    /// An invalid environment setting; the message names it.
    #[error("invalid environment config: {0}")]
    Config(String),
    /// The ROM image could not be parsed.
    #[error("rom: {0}")]
    Rom(#[from] warpzone_emu::RomError),
    /// The emulator could not be built for the ROM.
    #[error("emulator: {0}")]
    Emu(#[from] warpzone_emu::EmuError),
    /// Pressing start did not bring the game to the target stage within the frame limit.
    #[error(
        "the game did not reach stage {stage} after {frames} frames of the start-screen skip: is this a Super Mario Bros ROM?"
    )]
    StartScreenSkip {
        /// The stage the skip was heading for, as `W-S`.
        stage: String,
        /// NES frames spent before giving up.
        frames: u64,
    },
    /// `step` was called after the episode ended without a `reset`.
    #[error("cannot step a finished episode: call reset first")]
    StepAfterDone,
    /// The emulated CPU jammed; carries the emulator's message.
    #[error("the emulated CPU stopped: {0}")]
    CpuHalted(String),
    /// A saved state could not be decoded or belongs to another ROM.
    #[error("saved state: {0}")]
    State(String),
    /// A vectorised env's worker thread failed to start, panicked or did not answer.
    #[error("vectorised env: {0}")]
    Thread(String),
}
