"""The person at the robot, asked on the terminal: places and moves the object, measures a free
perturbation, judges the lift. (The virtual lab answers the same questions:
``trials.lab.virtual_client.VirtualLabOperator``.)"""

from __future__ import annotations

import math


class ConsoleOperator:
    """The person at the robot, asked on the terminal."""

    def __init__(self, ask=input, echo=print, assume_yes: bool = False):
        self._input, self.echo, self.assume_yes = ask, echo, assume_yes
        self.declined = "not started"  # the line run_lab_trial prints when the plan is not confirmed

    def ask(self, question: str) -> str:
        """A closed standard input mid-trial (a pipe that ran out, a terminal gone) is the operator
        leaving: the trial stops as on Ctrl-C, the arm stopped and the episode logged."""
        try:
            return self._input(question)
        except EOFError:
            raise KeyboardInterrupt from None

    def confirm(self, text: str) -> bool:
        self.echo(text)
        if self.assume_yes:
            return True
        try:
            answer = self._input("Start the trial with this plan? [y/N] ")
        except EOFError:  # nobody to answer: no
            self.declined = "not started: standard input is closed, so nobody confirmed the plan (--yes starts without asking)"
            return False
        return answer.strip().lower() in ("y", "yes")

    def place_object(self, name: str) -> None:
        self.ask(f"Place the {name} at its marked nominal pose, step back, press Enter ")

    def perturb(self, d, pivot_xy) -> None:
        self.ask(f"Vision is off. Move the object: rotate {math.degrees(d[2]):+.1f} deg about "
                 f"({pivot_xy[0]:.3f}, {pivot_xy[1]:.3f}) m, then shift dx {d[0] * 1000:+.1f} mm, "
                 f"dy {d[1] * 1000:+.1f} mm; press Enter ")

    def free_perturbation(self) -> None:
        self.ask("Vision is off. Move the object by hand (keep it in the workspace), press Enter ")

    def measure_perturbation(self) -> tuple[float, float, float]:
        while True:
            text = self.ask("Measured displacement of the object before the grasp: dx_mm dy_mm dyaw_deg ")
            try:
                dx, dy, dyaw = (float(v) for v in text.split())
                return dx / 1000, dy / 1000, math.radians(dyaw)
            except ValueError:
                self.echo("  three numbers, e.g. 12 -8 15")

    def judge_lift(self) -> bool:
        while True:
            a = self.ask("Did the gripper lift the object 5 cm and hold it? [y/n] ").strip().lower()
            if a in ("y", "yes", "n", "no"):
                return a.startswith("y")
