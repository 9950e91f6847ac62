"""`delfly fly|evaluate|fly-in-process` hand every argument to the experiment's own parser."""

import pytest
from delfly_bringup.cli.main import EXPERIMENTS, main


@pytest.mark.parametrize('verb', sorted(EXPERIMENTS))
def test_experiment_verbs_reach_their_own_parser(verb, capsys) -> None:
    with pytest.raises(SystemExit) as stopped:
        main([verb, '--help'])
    assert stopped.value.code == 0
    assert 'usage:' in capsys.readouterr().out


def test_a_bad_experiment_argument_is_a_usage_error(capsys) -> None:
    with pytest.raises(SystemExit) as stopped:
        main(['fly', '--duration', '-5'])
    assert stopped.value.code == 2
    assert '--duration must be > 0' in capsys.readouterr().err
