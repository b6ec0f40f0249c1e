"""The appliance: `sipose service` (boot-and-capture under systemd), its notify/watchdog protocol and the
status page. `notify` speaks sd_notify; `status_page` serves the status over HTTP; `app` runs it all."""
