"""What is on the tool mount, across sessions and restarts: every mount and unmount is
journaled before it moves and once it is settled; the tool goes back to its rack at the
end of each session and on stop; after a restart, a tool the verification pin sees is the
one the journal last mounted, and it is put back before anything else runs."""

from __future__ import annotations

import logging

from drivers.farmbot.errors import FarmbotError
from drivers.tools.errors import ToolError
from drivers.tools.rack import UNKNOWN
from edge.app.context import GardenContext, Paused

log = logging.getLogger(__name__)


class ToolKeeper:
    """Journals the mount events of the garden's machinery and keeps the UTM empty
    between sessions."""

    def __init__(self, garden: GardenContext) -> None:
        self.garden = garden

    async def on_change(self, event: str, tool: str | None) -> None:
        """A mount event of the rack (ToolRack.on_change): journaled, then reported."""
        journal = self.garden.journal_thread
        await journal.run(journal.journal.record_mount, self.garden.cycle, event, tool)
        if event in ("mounted", "unmounted", "named", "identified"):
            self.garden.report.event("tool", change=event, tool=tool)

    async def restore(self) -> str | None:
        """After a (re)start: a tool the pin sees but nobody named is the one the journal
        last mounted or unmounted (checked with the pin). What is on the UTM now."""
        machinery = self.garden.machinery
        if machinery.tool_on_mount() != UNKNOWN:
            return machinery.tool_on_mount()
        journal = self.garden.journal_thread
        last = await journal.run(journal.journal.last_mount)
        if last is None or last[1] is None:
            log.error("a tool is on the UTM and the journal never mounted one: which it is "
                      "is unknown")
            return UNKNOWN
        event, tool = last
        try:
            named = await machinery.name_tool(tool)
        except (ToolError, FarmbotError) as exc:
            log.error("the journal's tool %s (last %s) could not be confirmed: %s", tool,
                      event, exc)
            return machinery.tool_on_mount()
        log.warning("the UTM holds %s (the journal's last: %s %s)", named, event, tool)
        self.garden.report.event("tool restored", tool=named, journal_event=event)
        return named

    async def put_back(self, why: str) -> bool:
        """The tool on the UTM back in its rack (as a tool step of the running action; one
        whose mount was cut short is identified with the pin first); whether the UTM is
        empty now. A failure is reported, not raised."""
        machinery = self.garden.machinery
        tool = machinery.tool_on_mount()
        if tool is None:
            return True
        if tool == UNKNOWN:
            tool = "the tool on the UTM"
        try:
            await self.garden.tool_step(machinery.return_tool())
        except Paused:
            log.info("returning %s (%s) was paused: it stays on the UTM for now", tool, why)
            return False
        except (ToolError, FarmbotError) as exc:
            self.garden.report.error("tool", f"returning {tool} ({why}) failed: {exc}")
            return False
        log.info("%s returned to its slot (%s)", tool, why)
        return True
