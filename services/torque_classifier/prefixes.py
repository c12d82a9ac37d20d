"""The early model on an act's growing prefix, one sample at a time: no I/O.

An early-decision model classifies its act's prefix at every joint state from
``MIN_PREFIX`` samples on, until it is sure or the window is full: up to 36 passes of the
network for one act. Each pass through torch cost about 0.17–0.24 ms, so 100 robots whose
receivers act together would want over half a core for the passes alone (100 × 40 a second
× 0.17 ms; issue 18, docs/measured.md).

The prefix of the next joint state is the last one and one column more: the window is
taken against the act's first sample, which stays. A ``same``-padded convolution's output
at a column depends only on the columns within its kernel, so the new column changes only
the last ``right`` columns of the first block's output (those that read the zero padding
where it now stands), the last ``right₁ + right₂`` of the second's, and so on.
:class:`GrowingPrefix` keeps each block's output and computes only those columns, the
network held as float32 numpy arrays with each batch norm folded into its convolution.
Its probabilities are the network's to float rounding (the folding and a different
summation order: under 1e-5, tests/test_torque_classifier.py), not bit for bit; a prefix
that does not extend the last one (a new act, or one the stream re-cut from an earlier
onset) is computed whole.
"""

import numpy as np
from torch import nn

from services.torque_classifier.model import Classifier


class GrowingPrefix:
    """A ``channels``-layout :class:`Classifier` on prefixes that grow by one sample."""

    def __init__(self, classifier: Classifier, capacity: int) -> None:
        if classifier.config.layout != "channels":
            raise ValueError("a growing prefix needs the channels layout (one row per joint)")
        self.labels = classifier.config.labels
        self.capacity = capacity
        self._scale = np.asarray(classifier.config.joint_scale, dtype=np.float32)[:, None]
        self._blocks: list[tuple[np.ndarray, np.ndarray, int, int]] = []
        widths = [len(classifier.config.joint_scale)]
        modules = iter(classifier.model.features)
        for conv, norm, _relu in zip(modules, modules, modules, strict=True):
            assert isinstance(conv, nn.Conv1d) and isinstance(norm, nn.BatchNorm1d)
            assert norm.running_mean is not None and norm.running_var is not None
            weight = conv.weight.detach().double().numpy()  # (out, in, kernel)
            bias = conv.bias.detach().double().numpy() if conv.bias is not None else 0.0
            mean, var = norm.running_mean.double().numpy(), norm.running_var.double().numpy()
            gain = norm.weight.detach().double().numpy() / np.sqrt(var + norm.eps)
            shift = norm.bias.detach().double().numpy() - mean * gain
            kernel = weight.shape[2]
            left = (kernel - 1) // 2  # torch's "same": the odd one out on the right
            # (out, kernel · in): column j · in + c weighs input c at offset j − left.
            flat = (weight * gain[:, None, None]).transpose(0, 2, 1).reshape(len(weight), -1)
            folded_bias = bias * gain + shift
            self._blocks.append(
                (flat.astype(np.float32), folded_bias.astype(np.float32), left, kernel)
            )
            widths.append(len(weight))
        self._pad = max(kernel for *_, kernel in self._blocks)
        self._head = classifier.model.head.weight.detach().numpy().astype(np.float32)
        self._head_bias = classifier.model.head.bias.detach().numpy().astype(np.float32)
        # Each block's input, then the last block's output, zero outside the prefix.
        self._layers = [np.zeros((width, capacity + 2 * self._pad), np.float32) for width in widths]
        self._last: np.ndarray | None = None  # the prefix the layers hold
        self.whole = 0  # prefixes computed whole (the others: their new columns only)

    def probabilities(self, prefix: np.ndarray) -> np.ndarray:
        """(channels, L) prefix, against its first sample → the class probabilities."""
        length = prefix.shape[1]
        if not 0 < length <= self.capacity:
            raise ValueError(f"a prefix of {length} samples (1 to {self.capacity})")
        last = self._last
        grows = (
            last is not None
            and last.shape[1] == length - 1
            and np.array_equal(prefix[:, :-1], last)
        )
        if grows:
            first = length - 1  # the new column
        else:
            for layer in self._layers:
                layer.fill(0.0)
            first = 0
            self.whole += 1
        pad = self._pad
        self._layers[0][:, pad + first : pad + length] = prefix[:, first:] / self._scale
        for (flat, bias, left, kernel), source, target in zip(
            self._blocks, self._layers[:-1], self._layers[1:], strict=True
        ):
            right = kernel - 1 - left
            first = max(0, first - right)  # the columns that read the new input
            start = pad + first - left
            count = length - first
            columns = np.concatenate(
                [source[:, start + j : start + j + count] for j in range(kernel)], axis=0
            )
            out = flat @ columns
            out += bias[:, None]
            np.maximum(out, 0.0, out=out)
            target[:, pad + first : pad + length] = out
        pooled = self._layers[-1][:, pad : pad + length].sum(axis=1) / np.float32(length)
        logits = self._head @ pooled + self._head_bias
        logits -= logits.max()
        exp = np.exp(logits)
        self._last = prefix.copy()
        return (exp / exp.sum()).astype(float)
