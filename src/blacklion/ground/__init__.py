"""The ground system: the XTCE mission database generated from the FSW datasheet (``xtce``),
the command encoder and telemetry decoder on it (``mdb``), the procedure API shared by the
headless ground station and Yamcs (``procedure``) and the headless backend (``headless``)."""
