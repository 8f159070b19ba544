"""MuJoCo datasets: the continuous-track model, scenarios, sensor models, the generator and sweeps.

MuJoCo is imported only where a model is compiled or stepped, so importing this package is cheap.
"""

from omnifuse.sim.params import PhysicalParams

__all__ = ["PhysicalParams", "continuous_paper_cases"]


def continuous_paper_cases(**kwargs):  # type: ignore[no-untyped-def]
    """The paper's 9 cases on the continuous-track model (see :mod:`omnifuse.sim.continuous_cases`)."""
    from omnifuse.sim.continuous_cases import continuous_paper_cases as run

    return run(**kwargs)
