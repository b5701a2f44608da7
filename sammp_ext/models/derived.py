"""Tensors derived from parameters (scaled, reordered, transposed weights), kept between calls
that need no gradient: the one-scene inference path then builds them once, not at each call.

A derived value is recomputed when any of its source parameters changes: another storage
(``load_state_dict`` into new tensors, ``.to(device)``, ``p.data = ...``), another dtype, or an
in-place update (an optimizer step, ``load_state_dict``'s copy) bumping the tensor's version
counter. The sources' storages are held with the value, so a freed address cannot come back
under the same key. Only for paths without autograd: a cached tensor carries no graph.
"""

from __future__ import annotations

from collections.abc import Callable

import torch


def no_grad_needed(*tensors: torch.Tensor) -> bool:
    """True when no gradient can flow: autograd off, or no tensor requiring one."""
    return not torch.is_grad_enabled() or not any(t.requires_grad for t in tensors)


class Derived:
    """One cached tuple of tensors computed from source parameters by ``make``."""

    def __init__(self) -> None:
        self._entry: tuple[tuple[object, ...], tuple[torch.Tensor, ...], tuple[torch.Tensor, ...]]
        self._entry = ((), (), ())

    def get(
        self,
        sources: tuple[torch.Tensor, ...],
        make: Callable[[], tuple[torch.Tensor, ...]],
        *,
        keep: bool = True,
    ) -> tuple[torch.Tensor, ...]:
        """``make()`` of the current ``sources``, computed at the first call after a change;
        with ``keep`` False (a call that needs gradients: ``no_grad_needed`` is False) computed
        afresh and not kept. Parameters made inside ``torch.inference_mode`` (a model loaded
        there) have no version counter to tell a change by: their values are computed at each
        call, not kept."""
        if not keep or any(p.is_inference() for p in sources):
            return tuple(make())
        key = tuple((p.data_ptr(), p._version, p.dtype, p.device) for p in sources)
        entry = self._entry
        if entry[0] == key:
            return entry[1]
        with torch.inference_mode(False), torch.no_grad():
            value = tuple(t.detach().contiguous() for t in make())
            held = tuple(p.detach() for p in sources)
        self._entry = (key, value, held)  # one assignment: readers see old or new, whole
        return value

    def __deepcopy__(self, memo: dict[int, object]) -> Derived:
        return Derived()  # a copy's parameters are new tensors: nothing to carry over

    def __getstate__(self) -> dict[str, object]:
        return {}  # not saved with a pickled model

    def __setstate__(self, state: dict[str, object]) -> None:
        self._entry = ((), (), ())
