"""The command line: options and KEY=VALUE overrides in any order, in every subcommand."""

import itertools

import pytest

from uavrl.cli import parse_args


@pytest.mark.parametrize("command, options, overrides", [
    (["study", "recipes/study-quick.yaml"], ["--storage", "sqlite:///w.db", "--workers", "2", "--reevaluate", "SAC"],
     ["curriculum.0.timesteps=1500", "training.seed=3"]),
    (["tune", "recipes/tune/best-sac.yaml"], ["--storage", "sqlite:///w.db", "--heartbeat", "5"],
     ["curriculum.0.timesteps=1500"]),
    (["train", "recipes/quick.yaml"], ["--resume", "RUN"], ["algorithm.lr=1e-3", "training.seed=3"]),
])
def test_options_and_overrides_mix_in_any_order(command, options, overrides):
    """Each interleaving of the options (kept in pairs) and the overrides after the recipe
    parses to the same namespace as options first."""
    pairs = [options[i:i + 2] for i in range(0, len(options), 2)]
    expected = vars(parse_args([*command, *options, *overrides]))
    assert expected["overrides"] == overrides and expected["recipe"] == command[1]
    for cut in range(len(overrides) + 1):
        for order in itertools.permutations(pairs):
            flat = [a for p in order for a in p]
            for argv in ([*command, *overrides[:cut], *flat, *overrides[cut:]],
                         [command[0], *flat[:2], command[1], *overrides[:cut], *flat[2:], *overrides[cut:]]):
                assert vars(parse_args(argv)) == expected, argv


def test_an_override_after_an_option_reaches_the_study():
    """The form that once failed with `unrecognized arguments`."""
    args = parse_args(["study", "recipes/study-quick.yaml", "--storage", "sqlite:///w.db", "curriculum.0.timesteps=1500"])
    assert args.storage == "sqlite:///w.db" and args.overrides == ["curriculum.0.timesteps=1500"]
    assert args.func.__name__ == "_study"


def test_nested_subcommands_and_bad_commands_keep_argparses_messages(capsys):
    args = parse_args(["plot", "route", "--out", "x.png", "policies/sac.pt", "--episodes", "3"])
    assert (args.command, args.what, args.source, args.episodes) == ("plot", "route", "policies/sac.pt", 3)
    for argv, message in ((["bogus"], "invalid choice: 'bogus'"), (["plot"], "the following arguments are required"),
                          (["study", "s.yaml", "--no-such"], "unrecognized arguments: --no-such")):
        with pytest.raises(SystemExit) as exc:
            parse_args(argv)
        assert exc.value.code == 2 and message in capsys.readouterr().err
