// cupflow_mumps: sequential MUMPS for FreeFEM with the controls cupflow needs.
//
// FreeFEM's own MUMPS_seq plugin fixes MUMPS's controls.  This one takes them
// from the script and keeps the analysis between matrices of one pattern:
//
//   load "cupflow_mumps"
//   set(A, solver = sparsesolver, sym = 1,
//       lparams = [i1, v1, i2, v2, ...],    // ICNTL(i) = v pairs
//       dparams = [j1, w1, ...]);           // CNTL(j) = w pairs
//
// Six lparams indices are not MUMPS controls: [0, 1] keeps the last
// analysis (ordering and symbolic factorisation) and reuses it for the next
// matrix with the same sparsity pattern, as a Newton loop's tangents have;
// [-1, s] sets MUMPS's SYM for a half matrix (2, the default: general
// symmetric with pivoting; 1: LDL^T without pivoting, as FreeFEM's MUMPS_seq
// does, faster, valid when no small pivot appears: check the residual);
// [-2, v] prints MUMPS's statistics (v > 2); [-3, 1] factorises in single
// precision (SMUMPS: half the factors' memory) and refines every solve in
// double, x += S^-1 (b - A x), while the residual at least halves, to
// 1e-12 |b| (a final residual above 1e-8 |b| is a stall: the matrix is
// then factorised again in double and solved there); [-4, k] caps
// the refinement at k steps (10); [-5, k] sets the block low-rank
// dropping tolerance CNTL(7) = 10^-k.  Useful controls: ICNTL(7) ordering, ICNTL(14) workspace increase
// (%), ICNTL(22) = 1 out-of-core factors, ICNTL(35) = 2 block low-rank
// factorisation with CNTL(7) its dropping tolerance, ICNTL(37) compressed
// contribution blocks, ICNTL(10) iterative refinement steps.
//
// A failure (INFO(1) < 0) is printed and every solution of that matrix is NaN.
//
// The MUMPS driver (controls, instances, refinement) is cupflow_mumps.hpp, shared with
// cupflow_yeoh.  Build: ff-c++ cupflow_mumps.cpp -I/usr/include/mumps_seq -l... (see
// cupflow/plugin.py).

//ff-c++-LIBRARY-dep: mumps_seq blas libseq fc pthread
//ff-c++-cpp-dep:

#include <algorithm>
#include <iostream>
#include <vector>
using namespace std;

#include "ff++.hpp"
#include "cupflow_mumps.hpp"

namespace {

using cupflow::Controls;
using cupflow::Instance;
using cupflow::SInstance;
const char *const kWho = "cupflow_mumps";

// The analysis kept for reuse (lparams [0, 1]): at most one per precision, not in use by a
// live solver.
Instance *kept = nullptr;
SInstance *skept = nullptr;
Instance *&keptSlot(Instance *) { return kept; }
SInstance *&keptSlot(SInstance *) { return skept; }

void release_kept( ) {
  delete kept;
  kept = nullptr;
  delete skept;
  skept = nullptr;
}

}    // namespace

class CupflowMumps : public VirtualSolver< int, double > {
 public:
  // kinds of matrix taken: 1 unsymmetric, 2 symmetric, 4 positive, 8 indefinite, 16 sequential
  static const int orTypeSol = 1 | 2 | 4 | 8 | 16;
  typedef HashMatrix< int, double > HMat;
  HMat &A;
  Instance *inst = nullptr;
  SInstance *sinst = nullptr;
  Instance *fallback = nullptr;    // double factors of a matrix whose single refinement stalled
  bool useFallback = false;
  Controls ctl;
  bool failed = false;
  int cs = 0, cn = 0;

  CupflowMumps(HMat &AA, const Data_Sparse_Solver &ds, Stack)
    : VirtualSolver< int, double >(AA.half ? 1 : 0), A(AA),
      ctl(&ds.lparams[0], ds.lparams.N( ), &ds.dparams[0], ds.dparams.N( ), ds.verb, kWho) {}

  template< class I >
  void retire(I *&in) {
    if (in && ctl.reuse && in->analysed) {
      I *&slot = keptSlot(in);
      delete slot;
      slot = in;    // keep the analysis for the next matrix of this pattern
    } else {
      delete in;
    }
    in = nullptr;
  }

  ~CupflowMumps( ) {
    retire(inst);
    retire(sinst);
    delete fallback;
  }

  // a stalled single-precision solve: factorise the same matrix in double and solve there
  bool factorFallback( ) {
    if (!fallback) {
      fallback = new Instance(sinst->id.sym);
      fallback->irn = sinst->irn;
      fallback->jcn = sinst->jcn;
      fallback->pattern(A.n, A.nnz, fallback->irn.data( ), fallback->jcn.data( ));
    }
    A.CSR( );
    fallback->id.a = A.aij;    // CSR order, as irn and jcn
    useFallback = fallback->analyse(ctl, kWho) && fallback->factor(ctl, kWho, false);
    return useFallback;
  }

  // A failed phase is reported and poisons the solutions (NaN) instead of
  // stopping the script: the templates test every solution and cut the load
  // step or record the failure, which an exception here would bypass.
  template< class I >
  bool ok(I *in, const char *what) {
    if (!in->ok(kWho, what)) failed = true;
    return !failed;
  }

  template< class I >
  void init(I *&in) {
    int sym = A.half ? ctl.symmode : 0;
    vector< int > irn(A.nnz), jcn(A.nnz);
    A.CSR( );
    for (int i = 0; i < A.n; ++i)
      for (int k = A.p[i]; k < A.p[i + 1]; ++k) {
        irn[k] = i + 1;
        jcn[k] = A.j[k] + 1;
      }
    I *&slot = keptSlot(in);
    if (in == nullptr && slot && ctl.reuse && slot->id.sym == sym && slot->id.n == A.n &&
        slot->same_pattern(irn, jcn)) {
      in = slot;    // the pattern's analysis is still valid
      slot = nullptr;
    } else {
      if (in == nullptr && (kept || skept)) release_kept( );    // another pattern: free its factors first
      delete in;
      in = new I(sym);
      in->irn.swap(irn);
      in->jcn.swap(jcn);
    }
    in->pattern(A.n, A.nnz, in->irn.data( ), in->jcn.data( ));
  }

  void fac_init( ) {
    ffassert(A.n == A.m);
    failed = false;
    if (ctl.single)
      init(sinst);
    else {
      init(inst);
      inst->id.a = A.aij;    // CSR order, as irn and jcn
    }
  }

  template< class I >
  void analyse(I *in) {
    if (in->analysed) {
      if (ctl.verb > 1) cout << kWho << ": analysis reused, n = " << A.n << endl;
      return;
    }
    if (!in->analyse(ctl, kWho)) failed = true;
  }

  void fac_symbolic( ) {
    if (failed) return;
    if (ctl.single)
      analyse(sinst);
    else
      analyse(inst);
  }

  void fac_numeric( ) {
    useFallback = false;
    if (failed) return;
    A.CSR( );    // the values may have been reassembled since fac_init
    if (ctl.single) {
      sinst->af.assign(A.aij, A.aij + A.nnz);
      sinst->id.a = sinst->af.data( );
      if (!sinst->factor(ctl, kWho, true)) failed = true;
    } else {
      inst->id.a = A.aij;
      if (!inst->factor(ctl, kWho, false)) failed = true;
    }
  }

  void dosolver(double *x, double *b, int N, int trans) {
    const long n = A.n;
    if (failed) return cupflow::poison(x, N * n);
    if (ctl.single) {
      auto mul = [&](const double *v, double *Av) {
        fill(Av, Av + n, 0.);
        A.addMatMul(const_cast< double * >(v), Av, trans != 0);    // (FreeFEM takes it non-const)
      };
      for (int c = 0; c < N && !useFallback; ++c) {
        if (cupflow::refined(*sinst, int(n), mul, x + c * n, b + c * n, trans != 0, ctl, kWho)) continue;
        if (!factorFallback( )) {
          failed = true;
          return cupflow::poison(x, N * n);
        }
      }
      if (!useFallback) return;
    }
    Instance &dbl = useFallback ? *fallback : *inst;
    for (long k = 0; k < N * n; ++k) x[k] = b[k];
    if (!cupflow::solveDouble(dbl, x, N, trans != 0, kWho)) {
      failed = true;
      cupflow::poison(x, N * n);
    }
  }

  void UpdateState( ) {
    if (A.GetReDoNumerics( )) cn++;
    if (A.GetReDoSymbolic( )) cs++;
    this->ChangeCodeState(A.n, cs, cn);
  }
};

struct SeqMpi {
  SeqMpi( ) {
    int argc = 0;
    char **argv = 0;
    MPI_Init(&argc, &argv);
  }
  ~SeqMpi( ) {
    release_kept( );
    MPI_Finalize( );
  }
};
static SeqMpi seq_mpi;

static void Load_Init( ) {
  addsolver< CupflowMumps >("CUPFLOWMUMPS", 60, 3);    // sparsesolver, symmetric or not
  setptrstring(def_solver, "CUPFLOWMUMPS");
}
LOADFUNC(Load_Init)
