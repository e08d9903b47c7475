"""The edge application: the garden service that decides and reports.

- `config`: the TOML configuration (pydantic, `extra="forbid"`), environment overrides;
- `clock`: wall clock and a fast simulated clock, both time-zone aware;
- `schedule`: the garden cycle's daily tasks (irrigation, capture, estimation, pruning);
- `journal`: the SQLite (WAL) journal of states, actions, doses, prunes, errors, images;
- `machine`: the explicit states and which command each state allows;
- `commands`: the MQTT commands, validated with pydantic;
- `mqtt`: availability, state, events, commands and Home Assistant discovery (paho-mqtt);
- `hardware`: the FarmBot, tools and camera built from configuration (real or emulated);
- `estimator`, `planner`, `twin`: capture -> labels -> tracked GardenState -> prunes;
- `app`: `GardenApp`, the asyncio state machine tying them together;
- `service`: `polyprune run` (signals, sd_notify, the systemd watchdog);
- `cli`: `polyprune run | check-config | journal`.
"""
