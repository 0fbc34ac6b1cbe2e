"""Running the command line in the test process."""


def in_process(args, capsys):
    """``main(args)`` in this process: (exit code, stdout, stderr)."""
    from safe_joint_env.train.cli import main

    try:
        code = main(args)
    except SystemExit as exc:
        code = exc.code
    out = capsys.readouterr()
    return code, out.out, out.err


def spy_make_env_fn(monkeypatch, key, default):
    """Record the shield setting ``key`` of every ``make_env_fn`` call the run module makes.

    (``default`` stands in for calls without an `EnvSetting`.)

    Returns the list the values are appended to; the calls go through to the real factory.
    """
    import safe_joint_env.train.run as run_mod

    seen = []
    original = run_mod.make_env_fn

    def spy(setting, **kwargs):
        seen.append(getattr(getattr(setting, "settings", None), key, default))
        return original(setting, **kwargs)

    monkeypatch.setattr(run_mod, "make_env_fn", spy)
    return seen
