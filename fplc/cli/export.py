"""`fplc export`: registered in fplc.cli; its commands are defined in this module."""
