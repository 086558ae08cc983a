"""Software in the loop: the C loop with the plant, calibrated and measured over XCP (``calib sil``)."""
