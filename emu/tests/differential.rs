//! Differential test against tetanes-core 0.17 (an accurate per-dot emulator), forced to
//! NTSC with zeroed RAM: both run the real ROM under scripted and random pad input and
//! the full 2 KiB of CPU RAM must agree at every frame boundary.
//!
//! Frame boundaries: tetanes' `clock_frame` stops at the first instruction boundary after
//! its frame counter advances, at the start of line 240; our side uses
//! `Nes::run_until_scanline(240)`, the same point. (`run_frame` stops 342 dots later, just
//! after vblank starts; on frames where SMB's NMI work runs past line 240 the RAM would
//! then differ transiently.) After call i both have serviced NMIs 1..i-1 and the pad set
//! before call i is read by the NMI handler inside call i, so frames are compared with
//! no offset; on a mismatch the test searches offsets -2..=2 only to report drift.
//!
//! Run in release for speed: `cargo test -p warpzone-emu --release --test differential`.

use tetanes_core::input::JoypadBtnState;
use tetanes_core::prelude::*;
use warpzone_emu::{Nes, Rom};

fn rom_bytes() -> Vec<u8> {
    let path = std::env::var("WARPZONE_ROM")
        .map(std::path::PathBuf::from)
        .unwrap_or_else(|_| {
            std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../.assets/super-mario-bros.nes")
        });
    std::fs::read(&path).unwrap_or_else(|e| {
        panic!("cannot read the smb rom at {} ({e}); run scripts/setup.sh to fetch it or set WARPZONE_ROM", path.display())
    })
}

fn set_tetanes_pad(deck: &mut ControlDeck, pad: u8) {
    let j = deck.joypad_mut(Player::One);
    for (bit, b) in [
        (0x01, JoypadBtnState::A),
        (0x02, JoypadBtnState::B),
        (0x04, JoypadBtnState::SELECT),
        (0x08, JoypadBtnState::START),
        (0x10, JoypadBtnState::UP),
        (0x20, JoypadBtnState::DOWN),
        (0x40, JoypadBtnState::LEFT),
        (0x80, JoypadBtnState::RIGHT),
    ] {
        j.set_button(b, pad & bit != 0);
    }
}

#[test]
fn ram_matches_tetanes_for_20000_frames() {
    run_differential(None, 20_000, 0x5DEE_CE66_D1CE_4E5B);
}

#[test]
fn ram_matches_tetanes_on_4_1_and_8_3() {
    // Stage selection by RAM, as the environment does during its start-screen skip:
    // world, stage and area bytes written on both machines while the game starts.
    run_differential(Some((3, 0, 0)), 5_000, 0x1234_5678_9ABC_DEF1);
    run_differential(Some((7, 2, 2)), 5_000, 0x0F1E_2D3C_4B5A_6978);
}

/// Runs both emulators side by side for `total` frames and compares all of RAM each
/// frame; `stage` is (world - 1, stage - 1, area - 1) written during the start.
fn run_differential(stage: Option<(u8, u8, u8)>, total: usize, seed: u64) {
    let bytes = rom_bytes();
    let mut cfg = Config::default()
        .with_ram_state(RamState::AllZeros)
        .with_region(NesRegion::Ntsc)
        .with_headless_mode(HeadlessMode::NO_AUDIO | HeadlessMode::NO_VIDEO);
    cfg.sram_dir = None;
    // Our pad delivers the byte as given; tetanes would otherwise drop left+right.
    cfg.concurrent_dpad = true;
    let mut deck = ControlDeck::with_config(cfg);
    deck.load_rom("smb", &mut bytes.as_slice())
        .expect("tetanes loads the rom");
    deck.set_region(NesRegion::Ntsc);
    deck.reset(ResetKind::Hard);
    let mut nes = Nes::new(&Rom::from_bytes(&bytes).unwrap()).unwrap();

    let mut s: u64 = seed;
    let mut rnd = move || {
        s ^= s << 13;
        s ^= s >> 7;
        s ^= s << 17;
        s
    };
    let mut pad = 0u8;
    let mut mine: Vec<[u8; 2048]> = Vec::with_capacity(total);
    let mut theirs: Vec<[u8; 2048]> = Vec::with_capacity(total);
    for f in 0..total {
        // Phases: title screen idle, press start, scripted run right with jumps, random
        // pads (held 1-16 frames, no select), start taps (pause) now and then.
        pad = match f {
            0..=89 => 0,
            90..=99 => 0x08,
            100..=1999 => {
                if f % 40 < 12 {
                    0x81 | 0x02
                } else {
                    0x82
                }
            }
            _ => {
                if rnd() % 10 == 0 {
                    let r = rnd() as u8 & !0x04;
                    if rnd() % 50 == 0 { r } else { r & !0x08 }
                } else {
                    pad
                }
            }
        };
        // Keep lives topped up (same write on both) so random play never reaches game
        // over: the title-screen RAM clear after a game over runs with NMI off and is
        // not frame-synchronised, so its boundary state depends on the cycle phase at
        // power on (reported: with this disabled the runs diverge by one frame there).
        if f >= 2000 {
            nes.ram_mut()[0x75A] = 2;
            deck.wram_mut()[0x75A] = 2;
        }
        if let Some((w, st, area)) = stage
            && (90..400).contains(&f)
        {
            for (addr, v) in [(0x75F, w), (0x75C, st), (0x760, area)] {
                nes.ram_mut()[addr] = v;
                deck.wram_mut()[addr] = v;
            }
        }
        nes.set_pad(0, pad);
        set_tetanes_pad(&mut deck, pad);
        nes.run_until_scanline(240, false);
        let _clocked = deck.clock_frame().expect("tetanes runs");
        mine.push(*nes.ram());
        theirs.push(*deck.wram());
        if mine[f] != theirs[f] {
            let diffs: Vec<String> = (0..2048)
                .filter(|&i| mine[f][i] != theirs[f][i])
                .take(12)
                .map(|i| {
                    format!(
                        "{i:#06x}: ours {:#04x} tetanes {:#04x}",
                        mine[f][i], theirs[f][i]
                    )
                })
                .collect();
            let offset = (-2i64..=2).find(|&o| {
                let j = f as i64 + o;
                j >= 0 && (j as usize) < theirs.len() && mine[f] == theirs[j as usize]
            });
            panic!(
                "ram differs at frame {f} (pad {pad:#04x}); matching tetanes offset: {offset:?}; {}",
                diffs.join(", ")
            );
        }
    }
    if let Some((w, st, _)) = stage {
        // The game really played the selected stage once the writes stopped.
        assert_eq!(
            (mine[600][0x75F], mine[600][0x75C]),
            (w, st),
            "stage selection did not take"
        );
    }
}
