"""The Python renderer wrapper raises the project exception on bad input. (The binding itself is
covered by tests/support/ffi_cases/render.py, run by tests/test_ffi_errors.py.)"""

import numpy as np
import pytest
import trimesh

from sempose import InvalidInputError
from sempose.render import Renderer

K = np.array([[500.0, 0, 32], [0, 500, 24], [0, 0, 1]])


def test_wrapper_rejects_bad_inputs_with_the_project_exception():
    ren = Renderer([trimesh.creation.box(extents=[10, 10, 10])])
    with pytest.raises(InvalidInputError, match="mesh_ids: expected integers"):
        ren.render(K, 64, 48, np.array([0.5]), np.eye(3)[None], [[0, 0, 100.0]])
    with pytest.raises(InvalidInputError, match=r"R: expected shape \(1, 3, 3\)"):
        ren.render(K, 64, 48, [0], np.eye(3), [[0, 0, 100.0]])
    with pytest.raises(InvalidInputError, match="pad: must be >= 0"):
        ren.silhouettes(K, 64, 48, [0], np.eye(3)[None], [[0, 0, 100.0]], pad=-2)
    with pytest.raises(InvalidInputError, match="meshes"):
        Renderer([])
    with pytest.raises(InvalidInputError, match=r"meshes\[0\]\.colors: values must lie in \[0, 1\]"):
        Renderer.from_arrays([np.zeros((3, 3))], [[[0, 1, 2]]], [np.full((3, 3), 2.0)], [np.zeros((3, 3))])
