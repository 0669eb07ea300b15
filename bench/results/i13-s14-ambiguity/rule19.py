import sys; sys.path.insert(0, __import__('os').path.dirname(__import__('os').path.abspath(__file__)))
from rule2 import rows_of, evaluate
files=sys.argv[1:]; data={f:rows_of(f) for f in files}
import numpy as np
for amb in (False, True):
    print("ratio test" if amb else "no ratio test")
    for thr in np.arange(0.50, 0.96, 0.01):
        cells=[]; worst=0
        for f in files:
            s,_,_=evaluate(data[f], thr, amb)
            frac=s['wrong']/max(s['loc'],1); worst=max(worst,frac)
            cells.append(f"{s['within']:5.1f}/{s['wrong']}")
        print(f"  {thr:.2f} {'OK ' if worst<=0.005 else 'BAD'} " + " ".join(cells))
