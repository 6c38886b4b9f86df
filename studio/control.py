"""One controller at a time: the browser that arms the robot drives it until its run ends or it disarms.

While it holds control, other browsers see the run and may press Stop; everything else on the Run
tab is refused to them, and edits of the plan, scene or skeleton are refused to every browser (the
plan that was armed for is the one that runs). A call from Python (`client` None: a test, the
server itself) stands for the operator at the studio's machine and is always let through.
"""

from __future__ import annotations

from dataclasses import dataclass

NOT_YOURS = ("Another browser armed the robot and holds control until its run ends or it disarms: "
             "you can watch and press Stop, nothing else.")
ARMED = "the robot is armed: disarm it first (Run tab, Robot), or let its run end"


def client_id(client) -> int | None:
    return None if client is None else client.client_id


@dataclass
class Control:
    holder: int | None = None  # the client id of the browser in control; None: Python
    held: bool = False

    def take(self, client) -> None:
        self.holder, self.held = client_id(client), True

    def release(self) -> None:
        self.holder, self.held = None, False

    def permits(self, client) -> bool:
        """May `client` act on the Run tab (Stop is always allowed and never asks)?"""
        who = client_id(client)
        return not self.held or who is None or who == self.holder

    def holds(self, client) -> bool:
        return self.held and client is not None and client_id(client) == self.holder

    def describe(self) -> str:
        if not self.held:
            return "nobody holds control"
        return "control held by Python" if self.holder is None else f"control held by browser {self.holder}"
