"""Vehicle I/O over CAN: the ecoheat DBC, the codec, python-can bus adapters and drive logs."""
