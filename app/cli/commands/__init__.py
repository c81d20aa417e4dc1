"""The commands of ``python -m app``, by name: each module has ``HELP``, ``add_arguments(parser)``
and ``run(args) -> int``; heavy imports happen inside ``run`` so ``--help`` stays quick."""

from __future__ import annotations

from app.cli.commands import baseline, calibrate, doctor, kiosk, plan, reference, scenes, session, set_pin, shoot

# In the order ``--help`` lists them.
COMMANDS: dict = {"plan": plan, "shoot": shoot, "reference": reference, "baseline": baseline,
                  "calibrate": calibrate, "doctor": doctor, "kiosk": kiosk, "session": session,
                  "set-pin": set_pin, "scenes": scenes}

__all__ = ["COMMANDS"]
