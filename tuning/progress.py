"""The one progress bar of the commands (tuning, matching, batches): a tqdm bar on stderr.

``ProgressBar`` is the optimizers' ``callback(iteration, best_cost)`` (one step per
iteration after the first, the best cost shown beside the bar) and a plain counter
(``update``) for batches of jobs. Off when ``quiet``; without ``quiet`` tqdm shows it only
on a terminal.
"""

from __future__ import annotations


class ProgressBar:
    """A tqdm bar of ``total`` steps, 80 columns wide, named ``desc``.

    Args:
        total: Number of steps (0: unknown).
        desc: The bar's label.
        quiet: No bar at all.
        leave: Keep the finished bar on screen.
    """

    def __init__(self, total: int, desc: str, quiet: bool = False, *, leave: bool = False):
        from tqdm import tqdm

        # disable=None: tqdm decides (off when stderr is not a TTY)
        self.bar = tqdm(total=total, desc=desc, disable=True if quiet else None, leave=leave, ncols=80)

    def __call__(self, iteration: int, best: float) -> None:
        """The optimizers' callback: one step per iteration after iteration 0, the best cost shown."""
        if iteration > 0:
            self.bar.update(1)
        self.bar.set_postfix_str(f"best {best:.4g}", refresh=False)

    def update(self, n: int = 1) -> None:
        """Advance by ``n`` steps (one finished job)."""
        self.bar.update(n)

    def close(self) -> None:
        """Close the bar (leaves the terminal line as ``leave`` says)."""
        self.bar.close()


__all__ = ["ProgressBar"]
