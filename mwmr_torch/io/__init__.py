"""What a run leaves on disk: its folder and JSON files (:mod:`.rundir`), the logged samples and
summary (:mod:`.recorder`), TensorBoard (:mod:`.tblog`) and checkpoints (:mod:`.checkpoint`)."""
