"""The live view in Rerun: layers, recording, the viewer feed process, replay, the viewer start."""
