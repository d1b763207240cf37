//! The `info` dict: gym-super-mario-bros 9.1's keys (7.4's ten are among them), built in
//! Rust from the RAM the step read, with interned key strings.

use pyo3::intern;
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyTuple};
use warpzone_env::Info;
use warpzone_env::peer_v9::{ExtraInfo, V9Sum};

/// 9.1's label of a world: its number, or A-D for Lost Levels worlds 10-13.
pub fn world_label(world: u8, lost_levels: bool) -> String {
    if lost_levels && (10..=13).contains(&world) {
        ((b'A' + world - 10) as char).to_string()
    } else {
        world.to_string()
    }
}

/// Builds one step's `info`: `statics` (the task's fixed keys) first, then the RAM fields
/// and the 9.1 reward report `v9`.
pub fn info_dict<'py>(
    py: Python<'py>,
    i: &Info,
    e: &ExtraInfo,
    v9: &V9Sum,
    statics: &Bound<'py, PyDict>,
    lost_levels: bool,
) -> PyResult<Bound<'py, PyDict>> {
    let d = statics.copy()?;
    d.set_item(intern!(py, "area"), e.area)?;
    d.set_item(intern!(py, "coins"), i.coins)?;
    d.set_item(intern!(py, "enemy_types"), PyTuple::new(py, e.enemy_types)?)?;
    d.set_item(intern!(py, "flag_get"), i.flag_get)?;
    d.set_item(intern!(py, "is_dead"), e.is_dead)?;
    d.set_item(intern!(py, "is_dying"), e.is_dying)?;
    d.set_item(intern!(py, "is_game_over"), e.is_game_over)?;
    d.set_item(intern!(py, "is_stage_over"), e.is_stage_over)?;
    d.set_item(intern!(py, "is_world_over"), e.is_world_over)?;
    d.set_item(intern!(py, "left_x_pos"), e.left_x_pos)?;
    d.set_item(intern!(py, "level"), e.level)?;
    d.set_item(intern!(py, "life"), i.life)?;
    d.set_item(intern!(py, "player_state"), e.player_state)?;
    d.set_item(intern!(py, "powerup_level"), e.powerup_level)?;
    d.set_item(intern!(py, "score"), i.score)?;
    d.set_item(intern!(py, "stage"), i.stage)?;
    d.set_item(intern!(py, "status"), i.status.as_str())?;
    d.set_item(intern!(py, "status_value"), e.status_value)?;
    d.set_item(intern!(py, "time"), i.time)?;
    d.set_item(intern!(py, "world"), i.world)?;
    d.set_item(intern!(py, "x_pos"), i.x_pos)?;
    d.set_item(intern!(py, "x_pos_max"), e.x_pos_max)?;
    d.set_item(intern!(py, "y_pixel"), e.y_pixel)?;
    d.set_item(intern!(py, "y_pos"), i.y_pos)?;
    d.set_item(intern!(py, "y_viewport"), e.y_viewport)?;
    d.set_item(intern!(py, "clear"), i.flag_get)?;
    d.set_item(intern!(py, "death"), e.is_dying || e.is_dead)?;
    d.set_item(intern!(py, "lives"), i.life)?;
    d.set_item(intern!(py, "progress"), i.x_pos)?;
    d.set_item(intern!(py, "progress_max"), e.x_pos_max)?;
    d.set_item(
        intern!(py, "world_label"),
        world_label(i.world, lost_levels),
    )?;
    let c = PyDict::new(py);
    for (k, v) in v9.components.named() {
        c.set_item(k, v)?;
    }
    d.set_item(intern!(py, "reward_components"), c)?;
    d.set_item(intern!(py, "reward_total_unclipped"), v9.unclipped)?;
    d.set_item(intern!(py, "reward_total_clipped"), v9.clipped)?;
    Ok(d)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn lost_levels_worlds_past_9_are_letters() {
        assert_eq!(world_label(9, true), "9");
        assert_eq!(world_label(10, true), "A");
        assert_eq!(world_label(13, true), "D");
        assert_eq!(world_label(10, false), "10");
    }
}
