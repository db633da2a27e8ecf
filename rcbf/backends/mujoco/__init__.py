"""The MuJoCo multibody SRV02: datasheet derivation, the MJCF writer, model edits for effects, the backend."""
