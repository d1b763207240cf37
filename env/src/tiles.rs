//! The tiles observations, read from RAM: the visible screen as a 13x16 grid
//! ([`tiles`]), the grid with a row of Mario's exact state under it ([`tiles_state`]), or
//! MarI/O's box, the 13x13 metatiles centred on Mario ([`mario_box`]).
//! Cheap (no pixels are drawn) and small, so small models learn from them fast.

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

/// Rows of [`tiles_state`]: the grid's and the state row.
pub const STATE_ROWS: usize = ROWS + 1;

/// Bytes of [`tiles_state`]'s state row that carry a value; the rest are 0.
pub const STATE_FIELDS: usize = 9;

/// PreviousA_B_Buttons' bit for A (the game's own order: A is bit 7, B bit 6).
const A_HELD: u8 = 0x80;

/// 255 when A was held on the game's last frame, else 0: a jump starts only on a fresh
/// press, so with A held a jump action does not jump.
pub fn a_held_cell(r: &Ram) -> u8 {
    if r[0x000D] & A_HELD != 0 { 255 } else { 0 }
}

/// A signed RAM byte as an unsigned cell: `128 + scale * value`, clamped.
fn signed_cell(b: u8, scale: i32) -> u8 {
    (128 + scale * i32::from(b as i8)).clamp(0, 255) as u8
}

/// Writes the [`tiles`] grid and, as row 13, Mario's state at pixel precision (224
/// bytes). The grid places Mario and the terrain to the nearest 16 pixels, and two
/// stacked grids show his motion no finer: within a cell he cannot tell whether a jump
/// taken now clears a pit or how fast he rises. Timing a jump to the pixel is what makes
/// a run robust to a random action mid-air. The row, as uint8 cells under the model's
/// /255 scaling:
///
/// | cell | value |
/// |---|---|
/// | 0 | Mario's screen x ($03AD) |
/// | 1 | his screen y ($CE) |
/// | 2 | 16 * (his level x mod 16): where he stands in his metatile column |
/// | 3 | 16 * ((y + 8) mod 16): where he is in his row |
/// | 4 | 16 * (screen left mod 16): how far the grid is scrolled into its columns |
/// | 5 | 128 + 2 * horizontal speed ($57, signed; running is 40) |
/// | 6 | 128 + 16 * vertical speed ($9F, signed pixels a frame; up is negative) |
/// | 7 | 64 * float state ($1D: 0 on the ground, 1 jumping, 2 falling, 3 on the pole) |
/// | 8 | 255 when A was held on the last frame (PreviousA_B_Buttons, $0D), else 0 |
///
/// Cells 9..16 are 0. Cell 8 is there because the game jumps only on a fresh press of A
/// (A now and not on the frame before): with a frame skip every frame of a step holds the
/// same buttons, so a jump action right after another action with A does not jump, and
/// the grid alone cannot tell an agent which of the two it is in.
pub fn tiles_state(r: &Ram, out: &mut [u8]) {
    tiles(r, out);
    let row = &mut out[ROWS * COLS..STATE_ROWS * COLS];
    row.fill(0);
    let x = ram::x_pos(r) as i32;
    let y = r[0x00CE] as i32;
    let state = [
        r[0x03AD],
        r[0x00CE],
        (x.rem_euclid(16) * 16) as u8,
        ((y + 8).rem_euclid(16) * 16) as u8,
        (screen_left(r).rem_euclid(16) * 16) as u8,
        signed_cell(r[0x0057], 2),
        signed_cell(r[0x009F], 16),
        (i32::from(r[0x001D]) * 64).min(255) as u8,
        a_held_cell(r),
    ];
    row[..STATE_FIELDS].copy_from_slice(&state);
}

/// Cells from Mario to an edge of [`mario_box`] (MarI/O's `BoxRadius`).
pub const BOX_RADIUS: usize = 6;
/// Rows and columns of [`mario_box`].
pub const BOX_SIDE: usize = 2 * BOX_RADIUS + 1;

/// Metatile (row, column) in the level of the 16x16 box whose top-left is at `(x, y)`
/// (the cell its centre is in; row 0 is screen y 32..48, as in the block buffer).
fn level_cell(x: i32, y: i32) -> (i32, i32) {
    ((y + 8 - 32).div_euclid(16), (x + 8).div_euclid(16))
}

/// Writes MarI/O's input box into `out` (row-major, 169 bytes): the 13x13 metatiles of the
/// level around Mario's cell, solid or empty, with enemies marked; Mario is its centre
/// and is not marked. Unlike the screen grid it follows Mario up and down, so a pipe ahead
/// of him is the same input wherever he stands. Cells above or below the level's 13 rows,
/// and columns the block buffer does not hold (more than 8 behind the screen's left edge
/// or 16 beyond it), read as empty, as MarI/O reads off-level tiles.
pub fn mario_box(r: &Ram, out: &mut [u8]) {
    let out = &mut out[..BOX_SIDE * BOX_SIDE];
    out.fill(EMPTY);
    let left_col = screen_left(r).div_euclid(16);
    let loaded = (left_col - 8)..=(left_col + 16);
    let (mrow, mcol) = level_cell(ram::x_pos(r) as i32, r[0x00CE] as i32);
    let radius = BOX_RADIUS as i32;
    for i in 0..BOX_SIDE {
        let row = mrow + i as i32 - radius;
        if !(0..ROWS as i32).contains(&row) {
            continue;
        }
        for j in 0..BOX_SIDE {
            let col = mcol + j as i32 - radius;
            if col < 0 || !loaded.contains(&col) {
                continue;
            }
            let (page, c) = ((col as usize / 16) % 2, col as usize % 16);
            if r[0x0500 + page * 0xD0 + row as usize * 16 + c] != 0 {
                out[i * BOX_SIDE + j] = SOLID;
            }
        }
    }
    for slot in 0..5 {
        if r[0x000F + slot] == 0 {
            continue;
        }
        let x = r[0x006E + slot] as i32 * 256 + r[0x0087 + slot] as i32;
        let (row, col) = level_cell(x, r[0x00CF + slot] as i32);
        let (i, j) = (row - mrow + radius, col - mcol + radius);
        if (0..BOX_SIDE as i32).contains(&i) && (0..BOX_SIDE as i32).contains(&j) {
            out[i as usize * BOX_SIDE + j as usize] = ENEMY;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Ground in rows 11-12 of page 0, a ? block at level column 16 (page 1, column 0)
    /// row 7, the screen's left edge at level x 128 (screen column 8 is level column 16),
    /// Mario at level x 160, y 192.
    fn level_ram() -> [u8; 2048] {
        let mut r = [0u8; 2048];
        for row in 11..13 {
            for col in 0..16 {
                r[0x0500 + row * 16 + col] = 0x54;
            }
        }
        r[0x0500 + 0xD0 + 7 * 16] = 0xC0;
        r[0x071C] = 128;
        r[0x86] = 160;
        r[0xCE] = 192;
        r
    }

    #[test]
    fn ground_enemy_and_mario_land_in_their_cells() {
        // Mario: screen column 2, row 10.
        let mut r = level_ram();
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

    #[test]
    fn the_state_row_holds_marios_position_speed_and_state_under_the_grid() {
        let mut r = level_ram();
        // Level x 165 (5 px into his column), screen x 34, y 197, screen left 131.
        r[0x86] = 165;
        r[0x3AD] = 34;
        r[0xCE] = 197;
        r[0x071C] = 131;
        r[0x57] = 40; // running right
        r[0x9F] = 0xFC; // rising 4 px a frame
        r[0x1D] = 1; // jumping
        r[0x0D] = 0xC0; // A and B held on the last frame
        let mut grid = [0u8; ROWS * COLS];
        tiles(&r, &mut grid);
        let mut g = [0xAAu8; STATE_ROWS * COLS];
        tiles_state(&r, &mut g);
        assert_eq!(&g[..ROWS * COLS], &grid[..], "the grid is tiles' grid");
        let row = &g[ROWS * COLS..];
        assert_eq!(
            &row[..STATE_FIELDS],
            &[34, 197, 80, 208, 48, 208, 64, 64, 255]
        );
        assert!(row[STATE_FIELDS..].iter().all(|&c| c == 0));
        // Extremes clamp instead of wrapping.
        r[0x57] = 0x80;
        r[0x9F] = 0x7F;
        r[0x1D] = 7;
        r[0x0D] = 0x40; // B alone
        tiles_state(&r, &mut g);
        assert_eq!(&g[ROWS * COLS + 5..ROWS * COLS + 9], &[0, 255, 255, 0]);
    }

    #[test]
    fn the_box_is_centred_on_mario_and_follows_him_up() {
        // Mario: level cell (10, 10), the box's centre (6, 6).
        let mut r = level_ram();
        // A goomba at level x 200 (column 13), y 192 (row 10); another out of the box.
        r[0x0F] = 1;
        r[0x87] = 200;
        r[0xCF] = 192;
        r[0x10] = 1;
        r[0x88] = 44;
        r[0x6F] = 1;
        r[0xD0] = 192;
        let at = |b: &[u8], i: usize, j: usize| b[i * BOX_SIDE + j];
        let mut b = [0u8; BOX_SIDE * BOX_SIDE];
        mario_box(&r, &mut b);
        // The ground (level rows 11, 12) is box rows 7, 8, level columns 4..15 box
        // columns 0..11; column 16 (page 1) has no ground.
        assert!((0..12).all(|j| at(&b, 7, j) == SOLID && at(&b, 8, j) == SOLID));
        assert_eq!(at(&b, 7, 12), EMPTY);
        assert_eq!(at(&b, 3, 12), SOLID, "the ? block");
        assert_eq!(at(&b, 6, 9), ENEMY);
        assert_eq!(b.iter().filter(|&&c| c == ENEMY).count(), 1);
        assert_eq!(at(&b, 6, 6), EMPTY, "Mario is the centre, not marked");
        // Below the level's 13 rows: empty.
        assert!((0..BOX_SIDE).all(|j| at(&b, 9, j) == EMPTY));
        // Mario jumps 32 px: the ground moves 2 rows down the box, the enemy with it.
        r[0xCE] = 160;
        mario_box(&r, &mut b);
        assert!((0..12).all(|j| at(&b, 9, j) == SOLID && at(&b, 10, j) == SOLID));
        assert_eq!(at(&b, 8, 9), ENEMY);
        assert!((0..BOX_SIDE).all(|j| at(&b, 7, j) == EMPTY));
    }
}
