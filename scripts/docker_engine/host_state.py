"""The host state a dockerd could change (firewall rules, forwarding sysctls, interfaces): saved, compared, restored."""

from __future__ import annotations

import os
import re
import shutil
import subprocess
from dataclasses import dataclass
from pathlib import Path


def _capture(cmd: list[str]) -> str | None:
    if shutil.which(cmd[0]) is None:
        return None
    done = subprocess.run(cmd, capture_output=True, text=True)
    return done.stdout if done.returncode == 0 else None


@dataclass
class HostState:
    """Firewall rules, forwarding sysctls and network interfaces, to compare and restore."""

    nft: str | None
    iptables_legacy: str | None
    ip6tables_legacy: str | None
    sysctls: dict[str, str]
    links: set[str]

    @classmethod
    def capture(cls) -> HostState:
        """Snapshot the current state."""
        sysctls = {}
        for name in ("net/ipv4/ip_forward", "net/ipv6/conf/all/forwarding"):
            path = Path("/proc/sys") / name
            if path.exists():
                sysctls[name] = path.read_text().strip()
        return cls(
            nft=_capture(["nft", "list", "ruleset"]),
            iptables_legacy=_capture(["iptables-legacy-save"]),
            ip6tables_legacy=_capture(["ip6tables-legacy-save"]),
            sysctls=sysctls,
            links=set(os.listdir("/sys/class/net")),
        )

    def differences(self, now: HostState) -> list[str]:
        """List what differs in ``now`` (comments and counters of the saves are ignored)."""
        strip = lambda s: None if s is None else re.sub(r"(?m)^#.*\n|\[\d+:\d+\]", "", s)  # noqa: E731
        diffs = []
        if strip(self.nft) != strip(now.nft):
            diffs.append("nftables ruleset")
        if strip(self.iptables_legacy) != strip(now.iptables_legacy):
            diffs.append("iptables (legacy)")
        if strip(self.ip6tables_legacy) != strip(now.ip6tables_legacy):
            diffs.append("ip6tables (legacy)")
        diffs += [f"sysctl {k}" for k, v in self.sysctls.items() if now.sysctls.get(k) != v]
        diffs += [f"interface {name}" for name in sorted(now.links - self.links)]
        return diffs

    def restore(self) -> list[str]:
        """Put back what changed since this snapshot; returns what was restored."""
        now = HostState.capture()
        changed = self.differences(now)
        if "nftables ruleset" in changed:
            subprocess.run(["nft", "flush", "ruleset"], check=True)
            if self.nft and self.nft.strip():
                subprocess.run(["nft", "-f", "-"], input=self.nft, text=True, check=True)
        for saved, tool in ((self.iptables_legacy, "iptables"), (self.ip6tables_legacy, "ip6tables")):
            if saved is not None and f"{tool} (legacy)" in changed:
                subprocess.run([f"{tool}-legacy-restore"], input=saved, text=True, check=True)
        for name, value in self.sysctls.items():
            if now.sysctls.get(name) != value:
                (Path("/proc/sys") / name).write_text(value)
        for name in now.links - self.links:
            # Only what a Docker engine makes: its bridges and the host ends of container veths.
            if name == "docker0" or name.startswith(("br-", "veth")):
                subprocess.run(["ip", "link", "delete", name], capture_output=True)
        return changed
