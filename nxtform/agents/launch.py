"""A dry run's agents: `fly --dry-run --agents N` starts N brick agent processes over the
world's mock bricks, and (for a world that sees its floor with several cameras) one camera agent
per camera on the world's frame rings, all on 127.0.0.1, and flies through them.

The run's folder gets the fleet key (`agents.key`, mode 600), one part file per brick agent
(`agent-<k>.yaml`: about an equal share of the robots, in the fleet's order) and per camera
agent (`camera-agent-<name>.yaml`: every robot's marker), the controller's hosts file (`hosts.yaml`,
its `cameras:` the camera agents) and `agents.json` (each agent's pid and robots or camera, for
tests and people who want to kill one). The controller's session listens on a free loopback
port and every agent connects to it. Each agent's log is `<part file>.log`; agents end with
their parent.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from nxtform.agents.hosts import (
    HostsConfig,
    Link,
    link_entry,
    load_key,
    robot_entry,
    write_hosts_file,
    write_key,
    write_part_file,
)
from nxtform.agents.session import free_tcp_endpoint
from nxtform.config import FleetConfig

FLEET_ID = "dryrun"
CONTROLLER = "fly"
ENV_PARENT = "NXTFORM_AGENT_PARENT"  # as nxtform.commands.agent reads it
ENV_WORLD = "NXTFORM_WORLD"


@dataclass
class DryRunAgents:
    """The files and processes of a dry run's agents."""

    out: Path
    hosts: HostsConfig
    parts: list[Path]
    procs: list[subprocess.Popen] = field(default_factory=list)
    # camera agent name -> its calibration (the world's camera of that name)
    cameras: dict[str, Path] = field(default_factory=dict)

    @staticmethod
    def prepare(out: Path, fleet: FleetConfig, n: int,
                cameras: dict[str, Path] | None = None) -> DryRunAgents:
        """Key, part files and hosts file for `n` brick agents sharing `fleet`'s robots and a
        camera agent for each of `cameras` (name -> calibration file)."""
        key_file = out / "agents.key"
        if not key_file.exists():
            write_key(key_file)
        key = load_key(key_file)
        endpoint = free_tcp_endpoint()
        robots = list(fleet.robots)
        shares = [robots[k * len(robots) // n:(k + 1) * len(robots) // n] for k in range(n)]
        agent_net = Link(FLEET_ID, CONTROLLER, key, key_file, (), (endpoint,), 250)
        parts, agents = [], {}
        for k, share in enumerate(shares, start=1):
            name = f"agent-{k}"
            path = out / f"{name}.yaml"
            write_part_file(path, name, agent_net, share)
            parts.append(path)
            agents[name] = tuple(r.name for r in share)
        cams = dict(cameras or {})
        for name in cams:
            doc = {"agent": {"name": name, **link_entry(agent_net)},
                   "robots": [robot_entry(r) for r in robots]}
            (out / f"camera-agent-{name}.yaml").write_text(yaml.safe_dump(doc, sort_keys=False),
                                                     encoding="utf-8")
        net = Link(FLEET_ID, CONTROLLER, key, key_file, (endpoint,), (), 250)
        hosts = HostsConfig(net, agents, str(out / "hosts.yaml"), tuple(cams))
        write_hosts_file(out / "hosts.yaml", hosts)
        return DryRunAgents(out, hosts, parts, cameras=cams)

    def _commands(self) -> list[tuple[str, Path, list[str], dict[str, Any]]]:
        """(name, part file, command line, what agents.json says of it) of every agent."""
        py = [sys.executable, "-m", "nxtform", "agent"]
        out = [(p.stem, p, [*py, "bricks", "--fleet", str(p), "--dry-run"],
                {"robots": list(self.hosts.agents[p.stem])}) for p in self.parts]
        for name, calib in self.cameras.items():
            part = self.out / f"camera-agent-{name}.yaml"
            out.append((name, part, [*py, "camera", "--fleet", str(part), "--camera", str(calib),
                                     "--device", f"world:{name}"], {"camera": name}))
        return out

    def start(self, world_json: Path) -> None:
        """One process per part file, over the world of `world_json`."""
        env = {**os.environ, ENV_WORLD: str(world_json), ENV_PARENT: str(os.getpid())}
        listed = []
        for name, part, cmd, what in self._commands():
            log = open(part.with_suffix(".log"), "w", encoding="utf-8")  # noqa: SIM115
            proc = subprocess.Popen(cmd, env=env, stdout=log, stderr=subprocess.STDOUT,
                                    stdin=subprocess.DEVNULL, start_new_session=True)
            log.close()
            self.procs.append(proc)
            listed.append({"name": name, "pid": proc.pid, **what, "part_file": str(part)})
        (self.out / "agents.json").write_text(json.dumps({"agents": listed}, indent=1),
                                              encoding="utf-8")

    def exits(self) -> dict[str, int | None]:
        """Each agent's exit code so far (None: running)."""
        return {name: proc.poll()
                for (name, *_), proc in zip(self._commands(), self.procs, strict=True)}

    def stop(self, timeout_s: float = 3.0) -> None:
        """SIGTERM (they brake and leave), then SIGKILL for any still there; always reaped."""
        for proc in self.procs:
            if proc.poll() is None:
                proc.send_signal(signal.SIGTERM)
        for proc in self.procs:
            try:
                proc.wait(timeout_s)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(timeout_s)
