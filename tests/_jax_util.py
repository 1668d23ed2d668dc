"""Test helpers shared by the training tests."""


def persistent_compilation_cache(tmp_path_factory, name: str):
    """A persistent XLA cache for one test module and its child processes (identical steps
    compile once); JAX's settings are restored afterwards. Use as ``yield from`` in a module fixture."""
    import jax

    d = tmp_path_factory.mktemp(name)
    keys = ("jax_compilation_cache_dir", "jax_persistent_cache_min_compile_time_secs",
            "jax_persistent_cache_min_entry_size_bytes")
    old = {k: getattr(jax.config, k) for k in keys}
    jax.config.update("jax_compilation_cache_dir", str(d))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
    yield d
    for k, v in old.items():
        jax.config.update(k, v)
