"""The vectorised runs really vectorise: checked on the compiled object, not assumed.

The closed-loop vehicle is compiled by ``formation_blocks.engine.codegen.simd`` (the real system
compiler, its own cache folder per test) and the shared object is inspected with
binutils: it must call glibc's vector sine (``_ZGV...sin``) and hold packed
double-precision instructions; its numbers must equal ``Function.map``'s,
including a last, partial tile of vehicles.
"""

import re
import shutil
import subprocess

import casadi as ca
import numpy as np
import pytest

from formation_blocks.blocks.control import _vehicle_block
from formation_blocks.blocks.params import QuadrotorParams, VehicleGains
from formation_blocks.engine.codegen import simd as _simd


@pytest.fixture
def cache(tmp_path, monkeypatch):
    if not _simd.available():
        pytest.skip("no C compiler: the vectorised path is not built on this machine")
    folder = tmp_path / "cache"
    monkeypatch.setenv(_simd.CACHE_ENV, str(folder))
    monkeypatch.delenv("FORMATION_BLOCKS_SIMD", raising=False)
    return folder


def _vehicle():
    return _vehicle_block(QuadrotorParams(), VehicleGains()).update


def _libmvec() -> bool:
    """Whether the C compiler links glibc's vector math library here."""
    probe = subprocess.run(
        ["cc", "-x", "c", "-", "-o", "/dev/null", "-lmvec"],
        input="int main(void){return 0;}",
        capture_output=True,
        text=True,
        check=False,
    )
    return probe.returncode == 0


@pytest.mark.parametrize("count", [45, 96])  # a partial last tile, and whole tiles
def test_vehicle_kernel_matches_the_map(cache, count):
    fcn = _vehicle()
    fun = _simd.batched(fcn, count)
    assert fun is not None
    rng = np.random.default_rng(7)
    x = rng.uniform(-0.3, 0.3, (12, count))
    u = rng.uniform(-1.0, 1.0, (4, count))
    got = np.asarray(fun(0.5, ca.DM(x), ca.DM(u)))
    want = np.asarray(fcn.map(count)(0.5, ca.DM(x), ca.DM(u)))
    assert np.abs(want).max() > 1.0  # the inputs excite every term
    np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12)


@pytest.mark.skipif(
    shutil.which("nm") is None or shutil.which("objdump") is None, reason="binutils"
)
def test_vehicle_kernel_is_vector_code(cache):
    if not _libmvec():
        pytest.skip("no libmvec: the kernels cannot call vector sin/cos here")
    assert _simd.batched(_vehicle(), 64) is not None
    (lib,) = cache.glob("*.so")
    symbols = subprocess.run(
        ["nm", "-D", "--undefined-only", str(lib)], capture_output=True, text=True, check=True
    ).stdout
    assert re.search(r"_ZGV\w*_sin\b", symbols), symbols  # vector sine from libmvec
    assert not re.search(r"\bsincos\b", symbols), symbols  # no scalar sincos left
    code = subprocess.run(
        ["objdump", "-d", str(lib)], capture_output=True, text=True, check=True
    ).stdout
    packed = re.findall(r"\tv\w+pd\s+[^\n]*%[xyz]mm", code)
    assert len(packed) > 50, f"only {len(packed)} packed double instructions"
