"""Faulty user agents for the tests: each breaks the agent contract in its own way after a few frames."""

from agents.base import Control


class RaisesInAct:
    name = "raises"

    def reset(self, route, rng):
        self.n = 0

    def act(self, obs):
        self.n += 1
        if self.n > 10:
            raise RuntimeError("my planner broke")
        return Control(throttle=0.5)


class RaisesInReset:
    name = "raises-in-reset"

    def reset(self, route, rng):
        raise ValueError("no map")

    def act(self, obs):
        return Control()


class ReturnsTuple:
    name = "tuple"

    def reset(self, route, rng):
        pass

    def act(self, obs):
        return (0.0, 0.5, 0.0)


class ReturnsStrings:
    name = "strings"

    def reset(self, route, rng):
        pass

    def act(self, obs):
        return Control("left", "fast", "no")


class Slow:
    name = "slow"

    def reset(self, route, rng):
        self.n = 0

    def act(self, obs):
        import time

        self.n += 1
        if self.n > 5:
            time.sleep(5.0)
        return Control(throttle=0.3)


class RaisesInInit:
    name = "raises-in-init"

    def __init__(self):
        raise OSError("my model file is missing")

    def reset(self, route, rng):
        pass

    def act(self, obs):
        return Control()


class RaisesAtFrame50:
    """Drives on, then raises at frame 50 (the sweep's failure-isolation check)."""

    name = "raises50"

    def reset(self, route, rng):
        pass

    def act(self, obs):
        if obs.frame == 50:
            raise RuntimeError("planner lost at frame 50")
        return Control(throttle=0.3)


class ExitsInAct:
    name = "exits"

    def reset(self, route, rng):
        pass

    def act(self, obs):
        import sys

        if obs.frame >= 3:
            sys.exit(4)
        return Control(throttle=0.3)


class ExitsInInit:
    def __init__(self):
        import sys

        sys.exit(4)


class InterruptsInAct(ExitsInAct):
    name = "interrupts"

    def act(self, obs):
        if obs.frame >= 3:
            raise KeyboardInterrupt
        return Control(throttle=0.3)


class CtrlC(ExitsInAct):
    """Sends the process a real SIGINT, as a user's Ctrl-C does, at frame 3."""

    name = "ctrl-c"

    def act(self, obs):
        import os
        import signal

        if obs.frame == 3:
            os.kill(os.getpid(), signal.SIGINT)
        return Control(throttle=0.3)


class NameRaises(ExitsInAct):
    @property
    def name(self):
        raise RuntimeError("no name yet")


class EvilName(ExitsInAct):
    name = "../../evil/name"


class CtrlCInReset(ExitsInAct):
    """A real SIGINT while it loads its model in reset(), before the world's first frame."""

    name = "ctrl-c-in-reset"

    def reset(self, route, rng):
        import os
        import signal

        os.kill(os.getpid(), signal.SIGINT)
