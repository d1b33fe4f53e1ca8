"""The model room: :mod:`siptraj.model.network` (:class:`SIPTraj`, one :class:`SIPTrajOutput`
whatever the head), its modules (HASE and PGID, one per file in :mod:`siptraj.model.modules`, the
output heads in :mod:`siptraj.model.modules.heads`), their layers (:mod:`siptraj.model.layers`),
the goal anchors (:mod:`siptraj.model.anchors`) and a trained model's folder
(:mod:`siptraj.model.folder`)."""
