"""The farm: many beds' gardens gathered from a central MQTT broker into PostgreSQL."""
