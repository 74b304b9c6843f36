"""The experiments under benchmarks/ that back a claim of the chapter."""

import importlib

import numpy as np

maximization_bias = importlib.import_module("benchmarks.maximization_bias")


def test_vanilla_max_overestimates_and_the_split_estimator_does_not():
    vanilla, split, split_vs_picked = maximization_bias.estimation_errors(10, 100, 200, np.random.default_rng(0))
    # the max of 100 noisy means (noise std 1/sqrt(10)) lands well above the true maximum, every time
    assert vanilla.mean() > 0.3 and (vanilla > 0).mean() > 0.95
    # the held-out half scores the picked action without bias; against the true maximum it can only fall short
    assert abs(split_vs_picked.mean()) < 0.1
    assert split.mean() < 0.05 and split.mean() < vanilla.mean() - 0.4


def test_the_bias_shrinks_with_more_samples():
    errors = [maximization_bias.estimation_errors(n, 100, 100, np.random.default_rng(0))[0] for n in (2, 20, 1000)]
    biases = [e.mean() for e in errors]
    assert biases[0] > biases[1] > biases[2] > 0 and biases[2] < 0.05
