"""The farm bus: MQTT between the ponds, the weather station, the stations and the central
server (docs/farmbus.md)."""
