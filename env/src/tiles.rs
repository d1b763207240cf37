//! The tiles observation: the visible screen as a 13x16 grid read from RAM, as
//! MarI/O-style agents see it. Cheap (no pixels are drawn) and small, so small models
//! learn from it fast.

use crate::ram::{self, Ram};

/// Grid rows, 16 pixels each (row 0 is screen y 32..48).
pub const ROWS: usize = 13;
/// Grid columns, each 16 pixels wide, spanning the 256-pixel screen.
pub const COLS: usize = 16;
/// Cell value of empty space.
pub const EMPTY: u8 = 0;
/// Cell value of a non-empty metatile (ground, blocks, pipes: anything in the block buffer).
pub const SOLID: u8 = 85;
/// Cell value of an active enemy.
pub const ENEMY: u8 = 170;
/// Cell value of Mario.
pub const MARIO: u8 = 255;

/// Level x of the screen's left edge.
fn screen_left(r: &Ram) -> i32 {
    r[0x071A] as i32 * 256 + r[0x071C] as i32
}

/// Grid cell of a level position, if it is on screen. Row 0 is screen y 32..48.
fn cell(left: i32, x: i32, y: i32) -> Option<(usize, usize)> {
    let col = (x - left + 8).div_euclid(16);
    let row = (y + 8 - 32).div_euclid(16);
    if (0..COLS as i32).contains(&col) && (0..ROWS as i32).contains(&row) {
        Some((row as usize, col as usize))
    } else {
        None
    }
}

/// Writes the 13x16 grid for the current RAM into `out` (row-major, 208 bytes).
pub fn tiles(r: &Ram, out: &mut [u8]) {
    let left = screen_left(r);
    out[..ROWS * COLS].fill(EMPTY);
    for c in 0..COLS {
        // The metatile column under the centre of screen column c.
        let level_col = ((left + 16 * c as i32 + 8).max(0) / 16) as usize;
        let page = (level_col / 16) % 2;
        let col = level_col % 16;
        for row in 0..ROWS {
            if r[0x0500 + page * 0xD0 + row * 16 + col] != 0 {
                out[row * COLS + c] = SOLID;
            }
        }
    }
    for i in 0..5 {
        if r[0x000F + i] == 0 {
            continue;
        }
        let x = r[0x006E + i] as i32 * 256 + r[0x0087 + i] as i32;
        let y = r[0x00CF + i] as i32;
        if let Some((row, col)) = cell(left, x, y) {
            out[row * COLS + col] = ENEMY;
        }
    }
    if let Some((row, col)) = cell(left, ram::x_pos(r) as i32, r[0x00CE] as i32) {
        out[row * COLS + col] = MARIO;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ground_enemy_and_mario_land_in_their_cells() {
        let mut r = [0u8; 2048];
        // Ground in rows 11-12 of page 0.
        for row in 11..13 {
            for col in 0..16 {
                r[0x0500 + row * 16 + col] = 0x54;
            }
        }
        // A ? block at level column 16 (page 1, column 0), row 7.
        r[0x0500 + 0xD0 + 7 * 16] = 0xC0;
        // Screen left at level x 128: screen column 8 is level column 16.
        r[0x071C] = 128;
        // Mario at level x 160, y 192 -> screen column 2, row 10.
        r[0x86] = 160;
        r[0xCE] = 192;
        // A goomba at level x 300, y 192 -> column 11, row 10.
        r[0x0F] = 1;
        r[0x6E] = 1;
        r[0x87] = 44;
        r[0xCF] = 192;
        let mut g = [0u8; ROWS * COLS];
        tiles(&r, &mut g);
        assert_eq!(g[7 * COLS + 8], SOLID);
        assert_eq!(g[10 * COLS + 2], MARIO);
        assert_eq!(g[10 * COLS + 11], ENEMY);
        // Columns 0..8 of the screen are level columns 8..15 (page 0): ground there.
        assert!((0..8).all(|c| g[12 * COLS + c] == SOLID));
        // Columns 8.. are page 1 which has only the ? block.
        assert_eq!(g[12 * COLS + 9], EMPTY);
    }
}
