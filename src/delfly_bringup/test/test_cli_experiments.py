"""`delfly fly|evaluate|fly-in-process` hand every argument to the experiment's own parser."""

import pytest
from delfly_bringup.cli.main import EXPERIMENTS, main

pytestmark = pytest.mark.node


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


def test_tools_fly_starts_fresh_in_its_folder_or_goes_on_from_a_model_directory(tmp_path):
    """Every flight learns from nothing in its own model/ folder; --model-directory goes on
    from the flights saved there (autoload, the saved dictionary), --fresh with it starts
    from nothing there. The assignments pass the launcher's checks of the graph."""
    from delfly_bringup.experiments.closed_loop import overrides_for, parse_arguments
    from delfly_bringup.graph import apply_overrides, find_graph, load_graph

    output = tmp_path / 'flight'

    def learning(*argv: str) -> dict[str, str]:
        assignments = overrides_for(parse_arguments(list(argv)), output)
        apply_overrides(load_graph(find_graph('closed_loop_flight.yaml')), assignments)
        return dict(
            a.split('=', 1) for a in assignments if a.startswith(('learner.', 'histogram.'))
        )

    own = learning()
    assert own['learner.model_directory'] == str(output / 'model')
    assert own['histogram.dictionary_directory'] == str(output / 'model')
    assert own['learner.autoload'] == 'false'
    models = tmp_path / 'models'
    going_on = learning('--model-directory', str(models))
    assert going_on['learner.model_directory'] == str(models)
    assert going_on['histogram.dictionary_directory'] == str(models)
    assert 'learner.autoload' not in going_on and 'histogram.relearn_dictionary' not in going_on
    fresh = learning('--model-directory', str(models), '--fresh')
    assert fresh['learner.autoload'] == 'false' and fresh['histogram.relearn_dictionary'] == 'true'
