"""The public API used the way JAX users write it: nothing imported but ``jaxcross``, the first
use inside ``jax.jit``. A module constant created as a jnp array at import time would become a
tracer of the first trace and break every later one."""

import subprocess
import sys
import textwrap


def _run(code: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", textwrap.dedent(code)], capture_output=True,
                          text=True, timeout=300, env={"JAX_PLATFORMS": "cpu", "PATH": ""})


def test_separately_jitted_functions_and_a_vmapped_scan_in_a_fresh_interpreter():
    result = _run("""
        import jax, jax.numpy as jnp, jaxcross
        params = jaxcross.paper_params()

        @jax.jit
        def f(key):
            obs, state = jaxcross.reset(key, params)
            return obs.features.sum()

        @jax.jit
        def g(key):
            obs, state = jaxcross.reset(key, params)
            return jaxcross.step(key, state, 22, params)[2]

        @jax.jit
        def h(key):
            obs, state = jaxcross.reset(key, params)
            return jaxcross.step_auto(key, state, 18, params)[0].action_mask.sum()

        @jax.jit
        def rollout(keys):
            def one(key):
                obs, state = jaxcross.reset(key, params)
                def body(state, k):
                    obs, state, reward, *_ = jaxcross.step_auto(k, state, 22, params)
                    return state, reward
                return jax.lax.scan(body, state, jax.random.split(key, 50))[1].sum()
            return jax.vmap(one)(keys)

        key = jax.random.key(0)
        print(float(f(key)), float(g(key)), int(h(key)))
        print(rollout(jax.random.split(key, 4)).shape)
    """)
    assert result.returncode == 0, result.stderr[-2000:]
    assert "(4,)" in result.stdout


def _loads_jax(module: str) -> bool:
    result = _run(f"""
        import sys, {module}
        print("jax" in sys.modules)
    """)
    assert result.returncode == 0, result.stderr
    return result.stdout.strip() == "True"


def test_the_experiment_the_zoo_and_the_spec_load_without_jax():
    for module in ("experiment.session", "experiment.design", "experiment.trials",
                   "experiment.participants", "jaxcross.zoo", "jaxcross.zoo.cli", "jaxcross.spec",
                   "jaxcross.io", "jaxcross.paths", "jaxcross.learn.config",
                   "jaxcross.learn.settings"):
        assert not _loads_jax(module), f"import {module} loads jax"
    assert _loads_jax("jaxcross.core.presets")  # the check sees jax where it is loaded
