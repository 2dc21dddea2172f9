"""The room in the loop's arithmetic, without an audio server: its streaming convolution is the convolution."""

import numpy as np

from sim.room_loop import PartitionedConvolver


def test_the_partitioned_convolution_in_blocks_equals_the_whole_convolution_and_a_retune_keeps_the_past():
    rng = np.random.default_rng(1)
    block = 256
    x = rng.standard_normal(block * 30)
    h1, h2 = rng.standard_normal((4, 3000)), rng.standard_normal((4, 700))  # longer and shorter than a block
    conv = PartitionedConvolver(block)
    conv.set_filters(h1)
    out = [conv.process(x[i : i + block]) for i in range(0, 15 * block, block)]
    conv.set_filters(h2)  # the robot moved: the new room heard at once, on the sound already in the air
    out += [conv.process(x[i : i + block]) for i in range(15 * block, x.size, block)]
    got = np.concatenate(out, axis=1)
    cut = 15 * block
    want_before = np.stack([np.convolve(x, h)[:cut] for h in h1])
    want_after = np.stack([np.convolve(x, h)[cut : x.size] for h in h2])
    assert np.max(np.abs(got[:, :cut] - want_before)) < 1e-9
    assert np.max(np.abs(got[:, cut:] - want_after)) < 1e-9
