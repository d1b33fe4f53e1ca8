"""The model room: :mod:`siptraj.model.network` (:class:`SIPTraj`), its modules (HASE and PGID,
one per file in :mod:`siptraj.model.modules`), their layers (:mod:`siptraj.model.layers`) and the
goal anchors (:mod:`siptraj.model.anchors`)."""
