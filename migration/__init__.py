"""Self-propelled agents that learn to migrate through unsteady flows with minimal energy."""

__version__ = "0.1.0"

# The tasks as Gymnasium environments (migration.gym_env), registered by entry-point strings:
# nothing more of the package is imported until one is made.
GYMNASIUM_ENVS = ("DoubleGyre", "RayleighBenard")


def _register_gymnasium_envs() -> None:
    import gymnasium

    for name in GYMNASIUM_ENVS:
        env_id = f"migration/{name}-v0"
        if env_id not in gymnasium.registry:
            gymnasium.register(
                env_id,
                entry_point=f"migration.gym_env:{name}Env",
                vector_entry_point=f"migration.gym_env:{name}VectorEnv",
            )


_register_gymnasium_envs()
