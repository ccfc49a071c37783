"""CMixer: the exported C through ctypes as a px4mix.mixing.Mixer."""

from __future__ import annotations

import numpy as np
import pytest

from px4mix.errors import ConfigError
from px4mix.export import export_model
from px4mix.export.ctypes_mixer import CMixer
from px4mix.export.examples import paper_nn_artifact, sample_inputs
from px4mix.export.intref import fixed_point_forward
from px4mix.features import compute_features
from px4mix.mixing import Mixer, MixerState
from px4mix.models.artifact import forward, save_artifact


@pytest.fixture(scope="module")
def setup(tmp_path_factory):
    d = tmp_path_factory.mktemp("cm")
    art = paper_nn_artifact()
    save_artifact(d / "m", art)
    info = export_model(d / "m", d / "e", calibration=sample_inputs(6000, 1), onnx=False)
    return art, info


def test_is_a_mixer_and_matches_integer_reference(setup):
    art, info = setup
    m = CMixer(info.directory)
    assert isinstance(m, Mixer) and m.n_motors == 4
    u, x = sample_inputs(2000, 13)
    got = m.mix_batch(u, x)
    assert np.array_equal(got, fixed_point_forward(info.plan, u, x))  # bit-exact through ctypes
    assert np.abs(got - forward(art, u, x, clip=True)).max() <= 0.0005


def test_mix_from_state_uses_named_features(setup):
    art, info = setup
    m = CMixer(info.directory, emulate_dsp=True)
    st = MixerState(position_ned_m=np.array([1.0, -2.0, -3.0]), velocity_ned_mps=np.array([1.5, 0.2, -0.3]),
                    q_wxyz=np.array([0.995, 0.05, -0.03, 0.08]), euler_rad=np.array([0.1, -0.06, 0.16]),
                    angular_velocity_frd_radps=np.array([0.2, -0.1, 0.05]), height_agl_m=3.0)
    wrench = np.array([15.0, 0.1, -0.05, 0.02])
    x = compute_features(art.features, st.as_arrays())
    cmd = m.mix(wrench, st)
    assert cmd.shape == (4,) and np.all((cmd >= 0) & (cmd <= 1))
    assert np.array_equal(cmd, fixed_point_forward(info.plan, wrench[None], x)[0])  # fast path == reference
    np.testing.assert_allclose(cmd, forward(art, wrench[None], x, clip=True)[0], atol=5e-4)
    # a roll moment raises the motors on one side, lowers the other: the kernel sees the wrench, not a constant
    d = m.mix(wrench + [0, 0.3, 0, 0], st) - cmd
    assert np.sign(d).tolist() == np.sign(forward(art, (wrench + [0, 0.3, 0, 0])[None], x)[0] -
                                           forward(art, wrench[None], x)[0]).tolist()
    with pytest.raises(ConfigError, match="4 columns"):
        m.mix_batch(np.zeros((2, 3)))
