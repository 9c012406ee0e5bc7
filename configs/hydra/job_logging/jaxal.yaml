# jaxal's job logging (python -m jaxal): its own progress lines as "[jaxal] message" on the console and with
# time, logger and level in <run dir>/jaxal.log; other libraries only from WARNING on (matplotlib's font-cache INFO
# line stays out of the console, where the tables are printed, and out of the log).
version: 1
formatters:
  console:
    format: '[jaxal] %(message)s'
  other:
    format: '[%(name)s][%(levelname)s] %(message)s'
  file:
    format: '[%(asctime)s][%(name)s][%(levelname)s] - %(message)s'
handlers:
  console:
    class: logging.StreamHandler
    formatter: console
    stream: ext://sys.stdout
  other:
    class: logging.StreamHandler
    formatter: other
    stream: ext://sys.stdout
  file:
    class: logging.FileHandler
    formatter: file
    filename: ${hydra.runtime.output_dir}/${hydra.job.name}.log
loggers:
  jaxal:
    level: INFO
    handlers: [console, file]
    propagate: false
root:
  level: WARNING
  handlers: [other, file]
disable_existing_loggers: false
