"""The data room: what the network is fed.

* :mod:`siptraj.data.sample` one target-centric sample; :mod:`siptraj.data.batch` the :class:`Batch`
  contract and :func:`collate`; :mod:`siptraj.data.dataset` the on-disk cache of samples (splits);
  :mod:`siptraj.data.augment` mirroring.
* :mod:`siptraj.data.av1` (Argoverse 1 import), :mod:`siptraj.data.real` (samples from any
  kinprior tracks), :mod:`siptraj.data.bench` (the synthetic benchmark).
"""
