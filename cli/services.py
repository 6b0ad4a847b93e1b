"""The table of services: each one's settings, entry point and start-up errors, declared once.

``dino <service>`` and ``dino up`` are both built from it. Entries name their modules as
strings, so a command imports only the service it runs.
"""
from __future__ import annotations

import importlib
from dataclasses import dataclass


def _load(ref: str):
    module, name = ref.split(":")
    return getattr(importlib.import_module(module), name)


@dataclass(frozen=True)
class Service:
    help: str
    settings_ref: str  # "module:SettingsDataclass"
    run_ref: str  # "module:run", called as run(settings, stop_event)
    fatal_refs: tuple[str, ...] = ()  # start-up errors that say what to fix: one line, exit 1

    @property
    def settings(self) -> type:
        return _load(self.settings_ref)

    @property
    def run(self):
        return _load(self.run_ref)

    @property
    def fatal(self) -> tuple[type[Exception], ...]:
        common = ("proto.transport:RouterUnreachable", "proto.transport:SessionRefused",
                  "proto.access:CredentialsError")
        return tuple(map(_load, (*common, *self.fatal_refs)))


SERVICES = {
    "router": Service("run a Zenoh router (the run's, or one host's with --connect)",
                      "proto.router:RouterSettings", "proto.router:run_router",
                      ("proto.router:LinkError",)),
    "replay": Service("run the replay service", "replay.settings:ReplaySettings",
                      "replay.service:run", ("replay.server:SnapshotError",
                                              "replay.rate_limiter:DeadlockRisk")),
    "learner": Service("run the learner", "learner.settings:LearnerSettings",
                       "learner.service:run", ("learner.checkpoint:CheckpointError",)),
    "actor": Service("run one actor (a headless Chromium)", "actor.settings:ActorSettings",
                     "actor.service:run", ("actor.browser:BrowserMissing",)),
}
