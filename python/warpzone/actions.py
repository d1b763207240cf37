"""Action sets, as lists of button combinations (the names gym-super-mario-bros and
nes-py's JoypadSpace use), and the pad byte each combination presses."""

RIGHT_ONLY = [
    ["NOOP"],
    ["right"],
    ["right", "A"],
    ["right", "B"],
    ["right", "A", "B"],
]

SIMPLE_MOVEMENT = [
    ["NOOP"],
    ["right"],
    ["right", "A"],
    ["right", "B"],
    ["right", "A", "B"],
    ["A"],
    ["left"],
]

COMPLEX_MOVEMENT = SIMPLE_MOVEMENT + [
    ["left", "A"],
    ["left", "B"],
    ["left", "A", "B"],
    ["down"],
    ["up"],
]

# The two actions of the DDQN tutorial: run right, jump right.
RIGHT_JUMP = [["right"], ["right", "A"]]

BUTTONS = {
    "right": 0x80,
    "left": 0x40,
    "down": 0x20,
    "up": 0x10,
    "start": 0x08,
    "select": 0x04,
    "B": 0x02,
    "A": 0x01,
    "NOOP": 0x00,
}

NAMED = {
    "simple": SIMPLE_MOVEMENT,
    "right-only": RIGHT_ONLY,
    "complex": COMPLEX_MOVEMENT,
    "right-jump": RIGHT_JUMP,
}


def resolve(actions):
    """The button combinations `actions` names: a set name, a list of combinations, or
    None (the 256 pad bytes themselves)."""
    if actions is None:
        return None
    if isinstance(actions, str):
        key = actions.replace("_", "-").lower()
        if key not in NAMED:
            raise ValueError(
                f"unknown action set {actions!r}: use one of {sorted(NAMED)} "
                "or a list of button combinations such as [['right'], ['right', 'A']]"
            )
        return [list(c) for c in NAMED[key]]
    try:
        combos = [list(c) for c in actions]
    except TypeError:
        raise ValueError(
            f"actions={actions!r} is not an action set: pass a name such as 'simple' "
            "or a list of button combinations such as [['right'], ['right', 'A']]"
        ) from None
    if not combos:
        raise ValueError("actions is empty: pass at least one button combination")
    for combo in combos:
        for b in combo:
            if b not in BUTTONS:
                raise ValueError(
                    f"unknown button {b!r} in actions: use one of {sorted(BUTTONS)}"
                )
    return combos


def pad_byte(combo):
    """The pad byte of one button combination."""
    byte = 0
    for b in combo:
        byte |= BUTTONS[b]
    return byte


def pad_combo(byte):
    """The button combination of a pad byte (inverse of `pad_byte`)."""
    names = [b for b, bit in BUTTONS.items() if bit and byte & bit]
    return names or ["NOOP"]
