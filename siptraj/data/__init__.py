"""The data room: what the network is fed.

* :mod:`siptraj.data.sample` one target-centric sample; :mod:`siptraj.data.batch` the :class:`Batch`
  contract and :func:`collate`; :mod:`siptraj.data.dataset` the on-disk cache of samples (splits);
  :mod:`siptraj.data.augment` mirroring; :mod:`siptraj.data.bev_grid` the BEV grid every source
  shares (cell convention, frame transform, box rasters, the sensor-like channels);
  :mod:`siptraj.data.example` random example batches (``siptraj.example_batch``).
* :mod:`siptraj.data.av1` (Argoverse 1 import), :mod:`siptraj.data.av2` (Argoverse 2 scenarios),
  :mod:`siptraj.data.tracks` (windows of any track source kinprior reads, with
  :mod:`siptraj.data.windows`), :mod:`siptraj.data.scenes` (what the imports share: splits, the
  tracks-only BEV, a target's sample, the written split),
  :mod:`siptraj.data.real` (samples from any kinprior tracks), :mod:`siptraj.data.bench` (the
  synthetic benchmark).

Every function here takes the data contract, :class:`siptraj.config.DataConfig` (``cfg.data``).
"""
