"""Texton dictionaries: learning recovers known textures, files refuse damage."""

import json
from pathlib import Path

import numpy as np
import pytest
from delfly_ssl_learner.core import (
    DictionaryError,
    TextonDictionary,
    learn_dictionary,
    load_dictionary,
    save_dictionary,
)
from delfly_ssl_learner.core import textons as textons_module

COLOURS = np.array([(250, 10, 10), (10, 250, 10), (10, 10, 250), (240, 240, 240)])


def blocky_images(count=4, seed=0):
    """Images of 24×24 blocks of four flat colours: most patches are flat, so the textons
    must include those colours."""
    rng = np.random.default_rng(seed)
    images = []
    for _ in range(count):
        labels = rng.integers(0, 4, (5, 6))
        image = COLOURS[labels].repeat(24, axis=0).repeat(24, axis=1).astype(np.uint8)
        images.append(image)
    return images


def nearest_colour_error(dictionary):
    centres = dictionary.textons.reshape(dictionary.num_textons, -1, 3).mean(axis=1)
    return np.abs(centres[:, None, :] - COLOURS[None]).sum(-1).min(axis=0)


@pytest.mark.parametrize('method', ['competitive', 'kmeans'])
def test_learning_finds_each_texture(method):
    dictionary = learn_dictionary(
        blocky_images(),
        num_textons=8,
        method=method,
        patches_per_image=300,
        seed=1,
        iterations=3000 if method == 'competitive' else 30,
    )
    assert dictionary.num_textons == 8 and dictionary.patch_size == 5
    # Every colour has a texton close to it (flat patches dominate the sample).
    assert np.all(nearest_colour_error(dictionary) < 40)


def test_learning_is_deterministic_per_seed():
    first = learn_dictionary(blocky_images(), num_textons=6, iterations=500, seed=4)
    again = learn_dictionary(blocky_images(), num_textons=6, iterations=500, seed=4)
    other = learn_dictionary(blocky_images(), num_textons=6, iterations=500, seed=5)
    assert first.dictionary_id == again.dictionary_id
    assert first.dictionary_id != other.dictionary_id


def test_file_round_trip_keeps_textons_and_id(tmp_path):
    dictionary = learn_dictionary(blocky_images(), num_textons=6, iterations=500)
    path = tmp_path / 'room.textons'
    save_dictionary(dictionary, path)
    loaded = load_dictionary(path)
    np.testing.assert_array_equal(loaded.textons, dictionary.textons)
    assert loaded.dictionary_id == dictionary.dictionary_id
    assert [p.name for p in tmp_path.iterdir()] == ['room.textons']  # no temp files left


def test_damaged_or_forged_dictionary_files_are_refused(tmp_path):
    dictionary = TextonDictionary(np.full((2, 5, 5, 3), 100.0))
    path = tmp_path / 'd.textons'
    save_dictionary(dictionary, path)
    text = path.read_text()
    (tmp_path / 'cut.textons').write_text(text[: len(text) // 2])
    with pytest.raises(DictionaryError, match='truncated'):
        load_dictionary(tmp_path / 'cut.textons')
    document = json.loads(text)
    document['num_textons'] = 3
    (tmp_path / 'forged.textons').write_text(json.dumps(document))
    with pytest.raises(DictionaryError, match='checksum'):
        load_dictionary(tmp_path / 'forged.textons')
    with pytest.raises(DictionaryError, match='cannot read'):
        load_dictionary(tmp_path / 'missing.textons')


def test_invalid_textons_are_refused():
    with pytest.raises(DictionaryError):
        TextonDictionary(np.full((2, 5, 4, 3), 1.0))
    with pytest.raises(DictionaryError):
        TextonDictionary(np.full((2, 5, 5, 3), 300.0))
    with pytest.raises(DictionaryError):
        TextonDictionary(np.full((2, 5, 5, 3), np.nan))


def test_cli_learns_from_a_folder_and_writes_a_loadable_file(tmp_path, capsys):
    cv2 = pytest.importorskip('cv2')
    folder = tmp_path / 'frames'
    folder.mkdir()
    for index, image in enumerate(blocky_images(3)):
        cv2.imwrite(str(folder / f'{index}.png'), cv2.cvtColor(image, cv2.COLOR_RGB2BGR))
    output = tmp_path / 'out.textons'
    code = textons_module.main(
        [str(folder), '-o', str(output), '--textons', '8', '--iterations', '2000']
    )
    assert code == 0
    printed = capsys.readouterr().out
    assert 'reading 3 images' in printed and 'dictionary_id' in printed
    dictionary = load_dictionary(output)
    assert dictionary.num_textons == 8
    assert np.all(nearest_colour_error(dictionary) < 40)  # colours came through as RGB
    assert textons_module.main([str(tmp_path / 'nothing'), '-o', str(output)]) == 1


SAMPLE_BAG = Path(__file__).resolve().parents[3] / 'bags' / 'sim_flight_40s'


def test_cli_learns_from_a_recorded_flight_with_topic_stride_and_seconds(tmp_path, capsys):
    output = tmp_path / 'room.json'
    code = textons_module.main(
        [str(SAMPLE_BAG), '-o', str(output), '--textons', '6', '--stride', '10']
        + ['--seconds', '9.95', '--iterations', '300', '--patches-per-image', '50']
    )
    assert code == 0, capsys.readouterr().err
    printed = capsys.readouterr().out
    # 100 images in the first 9.95 s after the first (0.0 .. 9.9 s), every 10th of them.
    assert 'read 10 of 100 images of camera/image_raw' in printed
    dictionary = load_dictionary(output)
    assert dictionary.num_textons == 6 and dictionary.parameters['num_images'] == 10
    # The .mcap file itself reads the same; a namespaced topic name matches by suffix.
    again = tmp_path / 'again.json'
    args = ['-o', str(again), '--textons', '6', '--stride', '10', '--seconds', '9.95']
    args += ['--iterations', '300', '--patches-per-image', '50', '--topic', '/camera/image_raw']
    assert textons_module.main([str(SAMPLE_BAG / 'sim_flight_40s.mcap'), *args]) == 0
    assert load_dictionary(again).dictionary_id == dictionary.dictionary_id


def test_cli_refuses_a_flight_without_that_topic_and_bad_options(tmp_path, capsys):
    output = tmp_path / 'room.json'
    assert textons_module.main([str(SAMPLE_BAG), '-o', str(output), '--topic', 'rear/image']) == 1
    assert "no images on a topic ending in 'rear/image'" in capsys.readouterr().err
    assert not output.exists()
    for bad in (['--stride', '0'], ['--seconds', '-1']):
        with pytest.raises(SystemExit):
            textons_module.main([str(SAMPLE_BAG), '-o', str(output), *bad])
