"""The room suite: flights in named rooms, the in-flight dictionary, every learner scored."""

import json

import numpy as np
import pytest
from delfly_bringup.experiments import room_suite
from delfly_bringup.experiments.room_suite import InFlightDescriber, fly
from delfly_sim_bridge.sim.troubles import MIXES, trouble_values
from delfly_ssl_learner.core.histogram import HistogramExtractor
from delfly_ssl_learner.core.textons import InFlightSettings

pytestmark = pytest.mark.node

SHORT = [
    '--duration', '40', '--held-out-duration', '20', '--set', 'in_flight.seconds=5',
    '--jobs', '1',
]  # fmt: skip


def test_the_describer_publishes_nothing_before_the_dictionary_is_frozen():
    describer = InFlightDescriber(InFlightSettings(seconds=3.0), (10, 7))
    flight = fly('workshop', False, 1, 8.0, on_image=describer)
    described = describer.described()
    assert described.stamps[0] > flight.truth[0, 0] + 3.0  # the first 3 s only collected
    assert len(described.stamps) == len(flight.truth) - describer.stream.frames_before_frozen
    assert described.bins.shape[1:] == (3, 48)  # the default R
    np.testing.assert_allclose(described.bins.sum(axis=2), 1.0)


def test_the_describer_matches_in_blocks_what_frame_by_frame_histograms_give():
    # several blocks and a partial last one
    describer = InFlightDescriber(InFlightSettings(seconds=3.0), (10, 7), block_frames=16)
    flight = fly('workshop', False, 1, 8.0, keep_images=True, on_image=describer)
    described = describer.described()
    extractor = HistogramExtractor(describer.dictionary, grid=(10, 7))
    assert describer.stream.extractor is not None
    extractor.colour.seed(describer.stream.extractor.colour)  # the flight's white balance
    after = flight.images[describer.stream.frames_before_frozen :]
    assert len(after) == len(described.stamps) > 16
    expected = np.stack([extractor.compute_bins(image, 'rgb8') for image in after])
    np.testing.assert_array_equal(described.bins, expected)
    held_out = room_suite.describe_images(described.stamps, after, extractor)
    np.testing.assert_array_equal(held_out.bins, expected)


def test_a_flight_too_short_for_the_dictionary_is_an_error():
    describer = InFlightDescriber(InFlightSettings(seconds=30.0), (10, 7))
    fly('workshop', False, 1, 2.0, on_image=describer)
    with pytest.raises(ValueError, match='before the dictionary'):
        describer.described()


def test_suite_scores_every_learner_online_and_held_out_and_reuses_its_cache(tmp_path, capsys):
    cache, output = tmp_path / 'cache', tmp_path / 'out'
    args = ['--rooms', 'workshop', *SHORT, '--cache', str(cache), '--output', str(output)]
    args += ['--per-trouble', 'jpeg', '--frames', str(tmp_path / 'frames')]
    assert room_suite.main(args) == 0
    first = json.loads((output / 'rooms.json').read_text())
    conditions = first['rooms'][0]['conditions']
    assert set(conditions) == {'plain', 'disturbed', 'troubled', 'trouble:jpeg'}
    assert conditions['plain']['dictionary_id'] != conditions['disturbed']['dictionary_id']
    assert conditions['troubled']['troubles'] == list(MIXES['real'])
    assert conditions['trouble:jpeg']['troubles'] == ['jpeg']
    assert first['settings']['trouble_values'] == trouble_values('real')
    for condition in conditions.values():
        assert set(condition['learners']) == {'knn_clustered', 'knn', 'knn_fifo', 'widrow_hoff'}
        knn = condition['learners']['knn']
        assert knn['labelled_total'] > 0 and knn['near_collisions'] > 0
        assert knn['r_held_out'] is not None and -1 <= knn['r_held_out'] <= 1
    # The cross-lighting held-out: A's learners on B flown under another light.
    # Every learner is scored on it; r is None where a learner's estimate is constant on it
    # (raw textons under a dimmer light can put every patch in one bin: that is a result).
    plain = conditions['plain']['learners']
    assert all('r_held_out_other_light' in figures for figures in plain.values())
    lit = plain['widrow_hoff']['r_held_out_other_light']
    assert lit is not None and lit != plain['widrow_hoff']['r_held_out']
    assert len(list(cache.glob('workshop-*.npz'))) == 4
    table = (output / 'table.md').read_text()
    assert table.count('| workshop |') == 8  # the room table and the per-trouble table
    assert 'A → B other light' in table and 'jpeg: online / held-out' in table
    assert 'workshop: done' in capsys.readouterr().out
    # Same flights from the cache give the same figures; other learner settings differ.
    assert room_suite.main(args) == 0
    assert json.loads((output / 'rooms.json').read_text())['rooms'][0]['conditions'] == conditions
    assert room_suite.main([*args, '--set', 'knn_clustered.k=1']) == 0
    again = json.loads((output / 'rooms.json').read_text())['rooms'][0]['conditions']
    assert again['plain']['learners']['knn'] == conditions['plain']['learners']['knn']
    assert (
        again['plain']['learners']['knn_clustered']
        != conditions['plain']['learners']['knn_clustered']
    )
    # Replayed from the stored frames (another histogram cache): the same figures.
    replayed = [*args, '--cache', str(tmp_path / 'cache2')]
    assert room_suite.main(replayed) == 0
    assert json.loads((output / 'rooms.json').read_text())['rooms'][0]['conditions'] == conditions
    assert len(list((tmp_path / 'frames').glob('workshop-*.frames.zst'))) == 8  # 4 + 4 B
    # The troubles are part of the cache key: another mix is another flight.
    assert room_suite.main([*args, '--trouble', 'light']) == 0
    assert len(list(cache.glob('workshop-*.npz'))) == 5
    lighter = json.loads((output / 'rooms.json').read_text())['rooms'][0]['conditions']
    assert lighter['troubled']['troubles'] == ['light']
    assert lighter['troubled']['learners'] != conditions['troubled']['learners']


def test_suite_refuses_settings_it_does_not_know():
    with pytest.raises(SystemExit):
        room_suite.main(['--rooms', 'workshop', '--set', 'bogus.k=3'])
    with pytest.raises(SystemExit):
        room_suite.main(['--rooms', 'attic'])
    with pytest.raises(SystemExit):
        room_suite.main(['--rooms', 'workshop', '--trouble', 'fog'])


def test_suite_flies_a_room_file_and_names_it_by_its_name(tmp_path):
    room_file = tmp_path / 'den.yaml'
    room_file.write_text(
        'name: den\nrole: choosing\nsize: {width: 3.0, depth: 3.0, height: 2.5}\n'
        'start: {x: 0.8, y: 0.8}\nobstacles:\n'
        '  - {type: pillar, x: 2.0, y: 2.0, radius: 0.2, texture: procedural:dots:1}\n',
        encoding='utf-8',
    )
    output, cache = tmp_path / 'out', tmp_path / 'cache'
    args = ['--room', str(room_file), *SHORT, '--trouble', 'none', '--learners', 'knn']
    assert room_suite.main([*args, '--cache', str(cache), '--output', str(output)]) == 0
    document = json.loads((output / 'rooms.json').read_text())
    (result,) = document['rooms']
    assert result['room'] == 'den' and result['room_file'] == str(room_file)
    assert document['roles'] == {'den': 'choosing'}
    assert '| den | choosing |' in (output / 'table.md').read_text()
    # Cached under the file's name and a digest of its text: a changed file is flown anew.
    first = {path.name for path in cache.glob('den-*.npz')}
    assert first
    room_file.write_text(room_file.read_text().replace('x: 2.0', 'x: 1.9'), encoding='utf-8')
    assert room_suite.main([*args, '--cache', str(cache), '--output', str(output)]) == 0
    assert {path.name for path in cache.glob('den-*.npz')} > first
    # A bad file is refused before anything is flown.
    bad = tmp_path / 'bad.yaml'
    bad.write_text('size: {width: 3.0, depth: 3.0, height: 2.5}\nstart: {x: 9.0, y: 1.0}\n')
    with pytest.raises(SystemExit):
        room_suite.main(['--room', str(bad), *SHORT])


def test_a_room_that_fails_is_named_and_the_others_are_still_tabled(tmp_path, capsys):
    """A room whose in-flight dictionary is never learned (every surface one plain grey)
    fails; the room after it is flown and tabled, and the exit code says one failed."""
    blank, den = tmp_path / 'blank.yaml', tmp_path / 'den.yaml'
    plain = ', '.join(
        f'{side}: procedural:plain:1'
        for side in ('west', 'east', 'south', 'north', 'floor', 'ceiling')
    )
    common = (
        'role: choosing\nsize: {width: 3.0, depth: 3.0, height: 2.5}\nstart: {x: 0.8, y: 0.8}\n'
    )
    blank.write_text(f'name: blank\n{common}textures: {{{plain}}}\n', encoding='utf-8')
    den.write_text(f'name: den\n{common}', encoding='utf-8')
    output = tmp_path / 'out'
    args = ['--room', str(blank), '--room', str(den), *SHORT, '--trouble', 'none']
    assert room_suite.main([*args, '--learners', 'knn', '--output', str(output)]) == 1
    document = json.loads((output / 'rooms.json').read_text())
    assert [result['room'] for result in document['rooms']] == ['den']
    (failure,) = document['failed']
    assert 'blank.yaml' in failure and 'before the dictionary was learned' in failure
    assert '| den | choosing |' in (output / 'table.md').read_text()
    assert 'blank.yaml: FAILED' in capsys.readouterr().out
