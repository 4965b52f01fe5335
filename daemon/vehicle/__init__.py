"""The boundary to MAVSDK: nothing outside this package imports mavsdk."""
