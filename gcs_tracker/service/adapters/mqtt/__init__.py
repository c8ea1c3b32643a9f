"""MQTT (aiomqtt): the fix subscriber and the status publisher."""
