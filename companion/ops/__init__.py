"""Operations: the systemd service, the field checklist, flight logs and their replay."""
