"""A stand-in node for test_forkserver.py: says what it was given, then exits as asked."""
import json
import os
import sys
import time

if __name__ == '__main__':
    print(json.dumps({'argv': sys.argv[1:], 'cwd': os.getcwd(), 'env': os.environ.get('FORKED_CHILD'),
                      'name': __name__}), flush=True)
    if sys.argv[1:2] == ['sleep']:
        time.sleep(float(sys.argv[2]))
    sys.exit(int(os.environ.get('FORKED_CHILD_EXIT', '0')))
