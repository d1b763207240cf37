//! Errors of the environment crate.

/// Everything that can go wrong building or stepping an environment.
#[derive(Debug, thiserror::Error)]
pub enum EnvError {
    #[error("unknown button '{0}': use right, left, down, up, start, select, A, B or NOOP")]
    UnknownButton(String),
    #[error("an action set needs at least one button combination")]
    EmptyActionSet,
    #[error(
        "unknown action set '{0}': use right-only, simple, complex, right-jump, neat-14, or a list of button combinations"
    )]
    UnknownActionSet(String),
    #[error("action {index} is out of range for action set '{set}': valid actions are 0..{len}")]
    ActionOutOfRange {
        index: usize,
        len: usize,
        set: String,
    },
    #[error("unknown stage '{0}': use W-S with world 1-8 and stage 1-4, e.g. 1-1")]
    UnknownStage(String),
    #[error("invalid environment config: {0}")]
    Config(String),
    #[error("rom: {0}")]
    Rom(#[from] warpzone_emu::RomError),
    #[error("emulator: {0}")]
    Emu(#[from] warpzone_emu::EmuError),
    #[error(
        "the game did not reach stage {stage} after {frames} frames of the start-screen skip: is this a Super Mario Bros ROM?"
    )]
    StartScreenSkip { stage: String, frames: u64 },
    #[error("cannot step a finished episode: call reset first")]
    StepAfterDone,
    #[error("the emulated CPU stopped: {0}")]
    CpuHalted(String),
    #[error("vectorised env: {0}")]
    Thread(String),
}
