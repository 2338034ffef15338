"""The run's thread budget: the SLAM loop's torch pool gives the semantic worker a core while a
job is in flight (runtime.yield_core_to_semantic) and takes it back when the worker is idle."""

import torch

from objectfusion.run.thread_budget import SemanticCoreYield


def test_torch_runs_one_thread_fewer_while_the_worker_is_busy():
    before = torch.get_num_threads()
    try:
        torch.set_num_threads(2)
        y = SemanticCoreYield(2, True)
        y.update(False)
        assert torch.get_num_threads() == 2 and y.frames_reduced == 0
        y.update(True)
        y.update(True)
        assert torch.get_num_threads() == 1 and y.frames_reduced == 2
        y.update(False)
        assert torch.get_num_threads() == 2
        y.update(True)
        y.restore()  # the run ends with a job in flight: the full pool again
        assert torch.get_num_threads() == 2
        off = SemanticCoreYield(2, False)
        off.update(True)
        assert torch.get_num_threads() == 2 and not off.enabled
        assert not SemanticCoreYield(1, True).enabled  # nothing to give with one thread
    finally:
        torch.set_num_threads(before)

