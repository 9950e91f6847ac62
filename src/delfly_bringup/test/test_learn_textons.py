"""`learn_textons`: the command learns a loadable dictionary from a folder of images or from a
recorded flight (topic, stride, seconds), and refuses what it cannot use with one line."""

from pathlib import Path

import numpy as np
import pytest
from delfly_bringup.experiments import learn_textons
from delfly_ssl_learner.core import load_dictionary

pytestmark = pytest.mark.unit

COLOURS = np.array([(250, 10, 10), (10, 250, 10), (10, 10, 250), (240, 240, 240)])


def colour_block_images(count: int) -> list[np.ndarray]:
    """Images of 24x24 blocks of four flat colours, so the textons must contain those colours."""
    rng = np.random.default_rng(0)
    cells = [COLOURS[rng.integers(0, 4, (5, 6))] for _ in range(count)]
    return [cell.repeat(24, axis=0).repeat(24, axis=1).astype(np.uint8) for cell in cells]


def colour_error(dictionary) -> np.ndarray:
    """Per colour, how far the closest texton's mean colour is from it."""
    means = dictionary.textons.reshape(dictionary.num_textons, -1, 3).mean(axis=1)
    return np.abs(means[:, None, :] - COLOURS[None]).sum(-1).min(axis=0)


def test_cli_learns_from_a_folder_and_writes_a_loadable_file(tmp_path, capsys):
    cv2 = pytest.importorskip('cv2')
    folder = tmp_path / 'frames'
    folder.mkdir()
    for index, image in enumerate(colour_block_images(3)):
        cv2.imwrite(str(folder / f'{index}.png'), cv2.cvtColor(image, cv2.COLOR_RGB2BGR))
    output = tmp_path / 'out.textons'
    code = learn_textons.main(
        [str(folder), '-o', str(output), '--textons', '8', '--iterations', '2000']
    )
    assert code == 0
    printed = capsys.readouterr().out
    assert 'reading 3 images' in printed and 'dictionary_id' in printed
    dictionary = load_dictionary(output)
    assert dictionary.num_textons == 8
    assert np.all(colour_error(dictionary) < 40)  # colours came through as RGB
    assert learn_textons.main([str(tmp_path / 'nothing'), '-o', str(output)]) == 1


SAMPLE_BAG = Path(__file__).resolve().parents[3] / 'bags' / 'sim_flight_40s'


def test_cli_learns_from_a_recorded_flight_with_topic_stride_and_seconds(tmp_path, capsys):
    output = tmp_path / 'room.json'
    code = learn_textons.main(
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
    assert learn_textons.main([str(SAMPLE_BAG / 'sim_flight_40s.mcap'), *args]) == 0
    assert load_dictionary(again).dictionary_id == dictionary.dictionary_id


def test_cli_refuses_a_flight_without_that_topic_and_bad_options(tmp_path, capsys):
    output = tmp_path / 'room.json'
    assert learn_textons.main([str(SAMPLE_BAG), '-o', str(output), '--topic', 'rear/image']) == 1
    assert "no images on a topic ending in 'rear/image'" in capsys.readouterr().err
    assert not output.exists()
    for bad in (['--stride', '0'], ['--seconds', '-1']):
        with pytest.raises(SystemExit):
            learn_textons.main([str(SAMPLE_BAG), '-o', str(output), *bad])
