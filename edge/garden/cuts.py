"""What a pruning tool's cut does to a plant in the simulator, beyond the prune rate.

The seed paper (section VII, VIII) saw the rotary pruner tear its cuts, damage the cut leaf
and leave it vulnerable (both turnips of cycle 1R neared wilting by day 60), where the
shears cut cleanly and no plant of cycles 2L / 2R showed over-pruning. A cut's effect is
therefore the policy's prune rate (r <- r (1 - rate)) and, for a tearing tool, days during
which the plant does not grow while the cut heals. The rotary's 10 days are the twin's leaf
regrowth time (`LEAF_REGROW_DAYS`): a torn leaf is regrown before the plant spreads again.
"""

from __future__ import annotations

from dataclasses import dataclass

from edge.errors import UserError


@dataclass(frozen=True)
class CutEffect:
    """A tool's cut in the simulator: the plant does not grow for `recovery_days` days after."""

    tool: str
    recovery_days: int = 0

    def __post_init__(self) -> None:
        if self.recovery_days < 0:
            raise UserError(f"recovery days of the {self.tool} cut must be >= 0,"
                            f" got {self.recovery_days}")


LEAF_REGROW_DAYS = 10  # the twin: a new leaf grows where one was cut, this many days later
ROTARY_RECOVERY_DAYS = LEAF_REGROW_DAYS

CUT_EFFECTS: dict[str, CutEffect] = {
    # AlphaGardenSim's cut: the radius shrinks by the rate and nothing else happens
    "ideal": CutEffect("ideal", 0),
    "rotary": CutEffect("rotary", ROTARY_RECOVERY_DAYS),
    "shears": CutEffect("shears", 0),
}


def cut_effect(name: str) -> CutEffect:
    """The packaged cut effect of a tool (`ideal`, `rotary` or `shears`)."""
    try:
        return CUT_EFFECTS[name]
    except KeyError:
        raise UserError(f"unknown cut {name!r} (choose from {', '.join(CUT_EFFECTS)})") from None
