"""The tool rack and the universal tool mount (UTM): mounting and unmounting, verified.

The UTM's verification pin (63 by default) is an INPUT_PULLUP of the FarmBot board: a
mounted tool grounds it, so it reads 0 with a tool on and 1 without. Sequences (gantry mm,
see `config.ToolSlot`):

    mount(name)   travel over the slot at the safe height, lower to the slot's z, slide out
                  by the pull-out vector, rise to the safe height, verify: pin reads 0
    unmount()     travel over the pulled-out point, lower to the slot's z, slide into the
                  slot, rise to the safe height, verify: pin reads 1

A failed verification raises ToolMountError (the gantry is left at the safe height) and
the mounted tool becomes unknown until `identify()` or a successful (un)mount.

A mount or unmount cut short (the link lost mid-move, a board reset, a stall) leaves the
mounted tool unknown too, but not unknowable: the tool it was moving (`in_transit`) is the
only one that can be on the UTM, so `identify()` takes it for that one when the pin sees
a tool, and for none when it does not.

`on_change(event, tool)`, when set, is awaited before a mount or an unmount moves
("mounting", "unmounting") and when what is on the UTM is settled ("mounted",
"unmounted", "identified", "named"; tool None for none): the service journals it, so
that after a restart it knows which tool the verification pin sees.
"""

from __future__ import annotations

import logging
from collections.abc import Awaitable, Callable

from drivers.farmbot.gantry import Gantry
from drivers.farmbot.pins import PinMode
from drivers.tools.config import ToolSlot
from drivers.tools.errors import ToolConfigError, ToolMountError
from drivers.tools.motion import SafeMotion

log = logging.getLogger(__name__)
UNKNOWN = "?"


class ToolRack:
    """Slots by tool name; `mounted` is the tool on the UTM, None, or "?" (unknown)."""

    def __init__(self, motion: SafeMotion, slots: dict[str, ToolSlot],
                 verification_pin: int = 63) -> None:
        self.motion = motion
        self.slots = dict(slots)
        self.verification_pin = verification_pin
        self.mounted: str | None = UNKNOWN
        self.in_transit: str | None = None  # the tool of a mount / unmount under way
        self.on_change: Callable[[str, str | None], Awaitable[None]] | None = None

    async def _tell(self, event: str, tool: str | None) -> None:
        if self.on_change is not None:
            await self.on_change(event, tool)

    @property
    def gantry(self) -> Gantry:
        """The gantry the rack is served by."""
        return self.motion.gantry

    def slot(self, name: str) -> ToolSlot:
        """The slot of tool `name`; ToolConfigError for a tool the rack does not hold."""
        try:
            return self.slots[name]
        except KeyError:
            raise ToolConfigError(
                f"unknown tool {name!r}: the rack holds {sorted(self.slots)}"
            ) from None

    async def prepare(self) -> None:
        """Make the verification pin an INPUT_PULLUP."""
        await self.gantry.set_pin_mode(self.verification_pin, PinMode.INPUT_PULLUP)

    async def tool_present(self) -> bool:
        """Whether the verification pin says a tool is on the UTM (reads 0)."""
        return await self.gantry.read_pin(self.verification_pin) == 0

    async def identify(self, assumed: str | None = None) -> str | None:
        """Settle what is mounted: None when the pin sees no tool; `assumed` when it sees one
        (by default the tool of a mount or unmount that was cut short, see the module
        docstring).

        ToolMountError when a tool is present and `assumed` is None (which one is unknown:
        return it to its slot by hand, or say which it is).
        """
        cut_short = self.in_transit if self.mounted == UNKNOWN else None
        if assumed is None:
            assumed = cut_short
        if assumed is not None:
            self.slot(assumed)
        present = await self.tool_present()
        self.in_transit = None
        if not present:
            self.mounted = None
            await self._tell("identified", None)
        elif assumed is not None:
            if assumed == cut_short:
                log.warning("a mount or unmount of %s was cut short and the verification "
                            "pin sees a tool: it can only be %s", assumed, assumed)
            self.mounted = assumed
            await self._tell("identified", assumed)
        else:
            self.mounted = UNKNOWN
            raise ToolMountError(
                f"a tool is on the UTM (pin {self.verification_pin} reads 0) but which one is "
                f"unknown: put it back in its slot by hand, or name it (MQTT cmd/tool "
                f'{{"mounted": NAME}}, or polyprune hw tool --mounted NAME)'
            )
        return self.mounted

    async def name(self, name: str | None) -> str | None:
        """The operator says which tool is on the UTM (None: none), checked with the pin:
        ToolMountError when the pin says otherwise. Returns the name."""
        if name is not None:
            self.slot(name)
        present = await self.tool_present()
        if name is None and present:
            raise ToolMountError(f"pin {self.verification_pin} reads 0: a tool is on the UTM; "
                                 f"name it, or take it off by hand first")
        if name is not None and not present:
            raise ToolMountError(f"pin {self.verification_pin} reads 1: no tool is on the "
                                 f"UTM, so it is not {name}")
        self.mounted, self.in_transit = name, None
        log.info("the operator says the UTM holds %s", name or "nothing")
        await self._tell("named", name)
        return name

    async def ensure(self, name: str | None) -> list[str]:
        """Have `name` (or nothing, with None) on the UTM; the actions taken."""
        if name is not None:
            self.slot(name)
        if self.mounted == UNKNOWN:
            await self.identify()
        actions = []
        if self.mounted == name:
            return actions
        if self.mounted is not None:
            actions.append(f"unmount {self.mounted}")
            await self.unmount()
        if name is not None:
            actions.append(f"mount {name}")
            await self.mount(name)
        return actions

    async def mount(self, name: str) -> None:
        """Take tool `name` from its slot (see the module docstring)."""
        slot = self.slot(name)
        if self.mounted is not None:
            raise ToolMountError(f"cannot mount {name}: {self.mounted} is on the UTM")
        if await self.tool_present():
            self.mounted = UNKNOWN
            raise ToolMountError(f"cannot mount {name}: the UTM already holds a tool "
                                 f"(pin {self.verification_pin} reads 0)")
        log.info("mounting %s from (%.0f, %.0f, %.0f) mm", name, slot.x_mm, slot.y_mm, slot.z_mm)
        await self._tell("mounting", name)
        self.mounted, self.in_transit = UNKNOWN, name
        await self.motion.travel_xy(slot.x_mm, slot.y_mm)
        await self.motion.move_z(slot.z_mm, slot.speed_pct)
        await self.motion.rack_slide(slot.pull_out_dx_mm, slot.pull_out_dy_mm, slot.speed_pct)
        await self.motion.raise_to_safe()
        present = await self.tool_present()
        self.in_transit = None
        if not present:
            self.mounted = None
            await self._tell("unmounted", name)
            raise ToolMountError(
                f"mounting {name} failed: pin {self.verification_pin} reads 1 (no tool on the "
                f"UTM) after docking at slot ({slot.x_mm:.0f}, {slot.y_mm:.0f}, "
                f"{slot.z_mm:.0f}) mm: is the tool in its slot, and the slot position right?"
            )
        self.mounted = name
        await self._tell("mounted", name)

    async def unmount(self) -> None:
        """Put the mounted tool back in its slot (see the module docstring)."""
        name = self.mounted
        if name is None:
            return
        if name == UNKNOWN:
            raise ToolMountError("cannot unmount: which tool is mounted is unknown")
        slot = self.slot(name)
        log.info("returning %s to (%.0f, %.0f, %.0f) mm", name, slot.x_mm, slot.y_mm, slot.z_mm)
        await self._tell("unmounting", name)
        self.mounted, self.in_transit = UNKNOWN, name
        await self.motion.travel_xy(slot.x_mm + slot.pull_out_dx_mm,
                                    slot.y_mm + slot.pull_out_dy_mm)
        await self.motion.move_z(slot.z_mm, slot.speed_pct)
        await self.motion.rack_slide(-slot.pull_out_dx_mm, -slot.pull_out_dy_mm, slot.speed_pct)
        await self.motion.raise_to_safe()
        present = await self.tool_present()
        self.in_transit = None
        if present:
            self.mounted = name
            await self._tell("mounted", name)
            raise ToolMountError(
                f"unmounting {name} failed: pin {self.verification_pin} still reads 0 (the tool "
                f"is on the UTM) after docking at slot ({slot.x_mm:.0f}, {slot.y_mm:.0f}, "
                f"{slot.z_mm:.0f}) mm"
            )
        self.mounted = None
        await self._tell("unmounted", name)
