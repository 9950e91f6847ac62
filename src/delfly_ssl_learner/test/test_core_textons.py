"""Texton dictionaries: learning recovers known textures, files refuse damage."""

import json

import numpy as np
import pytest
from delfly_ssl_learner.core import (
    DictionaryError,
    TextonDictionary,
    learn_dictionary,
    load_dictionary,
    save_dictionary,
)

pytestmark = pytest.mark.unit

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
