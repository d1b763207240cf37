//! `warpzone env trace`: steps the peer-exact game with actions read one per line and
//! writes one JSON object per step with the values the peer's `info` dict would have.
//! This is the parity contract with gym-super-mario-bros.

use crate::EnvError;
use crate::actions::ActionSet;
use crate::ram::Stage;
use crate::smb::SmbEnv;
use std::io::{BufRead, Write};
use warpzone_emu::Rom;

/// What to trace.
#[derive(Debug, Clone)]
pub struct TraceOptions {
    /// `None` plays the full game.
    pub stage: Option<Stage>,
    /// Maps each input line's action index to a pad byte.
    pub actions: ActionSet,
    /// NES steps per line of input; rewards sum and the last step's info is printed.
    pub frame_skip: u32,
}

/// Why a trace stopped.
#[derive(Debug, thiserror::Error)]
pub enum TraceError {
    /// An input line is not an action index.
    #[error(
        "input line {line}: '{text}' is not an action index (one non-negative integer per line)"
    )]
    BadLine {
        /// 1-based input line number.
        line: usize,
        /// The line's text, trimmed.
        text: String,
    },
    /// An input line's action index is not in the action set.
    #[error("input line {line}")]
    Action {
        /// 1-based input line number.
        line: usize,
        /// The action-set error.
        #[source]
        source: EnvError,
    },
    /// Building or stepping the environment failed, or the options are invalid.
    #[error(transparent)]
    Env(#[from] EnvError),
    /// Reading the input or writing the output failed.
    #[error("i/o: {0}")]
    Io(#[from] std::io::Error),
}

/// One JSON line, keys in the order of the contract.
fn write_line<W: Write>(
    out: &mut W,
    step: u64,
    action: usize,
    reward: f32,
    done: bool,
    i: &crate::ram::Info,
) -> std::io::Result<()> {
    // Whole-number rewards print as `1.0`, like Python's float repr.
    let r = if reward.fract() == 0.0 {
        format!("{reward:.1}")
    } else {
        format!("{reward}")
    };
    writeln!(
        out,
        "{{\"step\": {step}, \"action\": {action}, \"reward\": {r}, \"done\": {done}, \"coins\": {}, \"flag_get\": {}, \"life\": {}, \"score\": {}, \"stage\": {}, \"status\": \"{}\", \"time\": {}, \"world\": {}, \"x_pos\": {}, \"y_pos\": {}}}",
        i.coins,
        i.flag_get,
        i.life,
        i.score,
        i.stage,
        i.status.as_str(),
        i.time,
        i.world,
        i.x_pos,
        i.y_pos
    )
}

/// Runs a trace; returns the number of steps written.
pub fn run<R: BufRead, W: Write>(
    rom: &Rom,
    opts: &TraceOptions,
    input: R,
    mut out: W,
) -> Result<u64, TraceError> {
    if opts.frame_skip == 0 {
        return Err(EnvError::Config("frame skip must be at least 1".into()).into());
    }
    let mut env = SmbEnv::new(rom, opts.stage)?;
    env.reset();
    let mut step = 0u64;
    for (n, line) in input.lines().enumerate() {
        let line = line?;
        let text = line.trim();
        if text.is_empty() || text.starts_with('#') {
            continue;
        }
        let action: usize = text.parse().map_err(|_| TraceError::BadLine {
            line: n + 1,
            text: text.to_owned(),
        })?;
        let pad = opts
            .actions
            .pad(action)
            .map_err(|source| TraceError::Action {
                line: n + 1,
                source,
            })?;
        let mut reward = 0.0;
        let mut last = None;
        for _ in 0..opts.frame_skip {
            let o = env.step(pad, false)?;
            reward += o.reward;
            let done = o.done;
            last = Some(o);
            if done {
                break;
            }
        }
        if let Some(o) = last {
            write_line(&mut out, step, action, reward, o.done, &o.info)?;
            if o.done {
                env.reset();
            }
        }
        step += 1;
    }
    out.flush()?;
    Ok(step)
}
