"""Public entry points return float64 without the user touching JAX's global config, and
importing jaxgran does not flip that config."""

import subprocess
import sys
import textwrap


def test_entry_points_are_float64_without_global_x64():
    code = textwrap.dedent(
        """
        import jax, numpy as np
        import jaxgran
        assert not jax.config.jax_enable_x64, "importing jaxgran flipped jax_enable_x64"
        p = jaxgran.Packing.from_arrays([[0.0, 0.0], [2.0, 0.0], [1.0, 1.7]], 1.0, gap_tolerance=0.1)
        assert p.positions.dtype == np.float64, p.positions.dtype
        law = jaxgran.LinearContactLaw(1000.0, 100.0, 10.0)
        sol = jaxgran.solve_discrete(p, law, forces=np.array([[0, 0], [1e-3, 0], [0, 2e-3]]), fixed=[0])
        assert sol.u.dtype == np.float64, sol.u.dtype
        C = jaxgran.constitutive_matrix(p, law)
        assert C.dtype == np.float64, C.dtype
        assert not jax.config.jax_enable_x64
        print("ok")
        """
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-3000:]
    assert out.stdout.strip().endswith("ok")
