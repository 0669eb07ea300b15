cd /work/main && source .venv/bin/activate
D="python /tmp/s12/dump2.py"; O=/tmp/s12/d
mkdir -p $O
case $1 in
a)
$D /tmp/s5/office-off/robot robot /tmp/s6/prep-off $O/off.pkl
$D /work/shared/data/tum-fr1-rpy tum /tmp/h6/prep-tum $O/tum.pkl
$D /work/shared/data/7scenes-redkitchen-50 7scenes /tmp/h6/prep-7s $O/7s.pkl
$D /tmp/h6/small/robot robot /tmp/h6/prep-small $O/small.pkl
$D /tmp/h6/small1/robot robot /tmp/h6/prep-small1 $O/small1.pkl
$D /tmp/h6/small2/robot robot /tmp/h6/prep-small2 $O/small2.pkl
$D /tmp/h6/small3/robot robot /tmp/h6/prep-small3 $O/small3.pkl
$D /tmp/h6/office/robot robot /tmp/h6/prep-office $O/office.pkl
$D /tmp/h6/small1/robot robot /tmp/h6/prep-small $O/neg-small1-small.pkl neg
$D /tmp/h6/small/robot robot /tmp/h6/prep-small1 $O/neg-small-small1.pkl neg
$D /tmp/h6/small2/robot robot /tmp/h6/prep-small3 $O/neg-small2-small3.pkl neg
$D /tmp/h6/small/robot robot /tmp/h6/prep-office $O/neg-small-office.pkl neg
$D /work/shared/data/tum-fr1-rpy tum /tmp/h6/prep-7s $O/neg-tum-7s.pkl neg
$D /work/shared/data/7scenes-redkitchen-50 7scenes /tmp/h6/prep-tum $O/neg-7s-tum.pkl neg
;;
b)
$D /tmp/s5/office-hard/robot robot /tmp/s6/prep-hard $O/hard.pkl
$D /tmp/h5/om/robot robot /tmp/s6/prep-om $O/om.pkl
;;
esac
