"""The install step brought the whole stack: these import only with their system libraries."""

import importlib

import pytest


@pytest.mark.parametrize("module", ["pyrealsense2", "rtde_control", "rtde_receive", "torch", "mujoco", "cv2"])
def test_stack_imports(module):
    assert importlib.import_module(module) is not None


def test_torch_is_usable():
    import torch

    assert float(torch.ones(3).sum()) == 3.0
